//! Soft Actor-Critic (Haarnoja et al. 2018), as Stable-Baselines3 and CleanRL run it on MuJoCo.
//!
//! One file, top to bottom: the configuration, the learner (twin critics with Polyak target
//! networks, a tanh-squashed Gaussian actor, automatic entropy tuning toward −|A|), one gradient
//! update, and the training loop with evaluation, logs and exact checkpoints.
//!
//! The update, for a batch (s, a, r, s', d) with r from the [`RewardSource`] (stored at
//! collection; an online reward such as DAC's discriminator first takes its own step and then
//! pays the sampled batch anew, see [`RewardSource::learn`] and [`RewardSource::relabel`]):
//! ```text
//! ã ~ π(·|s), α = exp(log α)                           (one actor pass, used twice below)
//! L(log α) = −log α · mean(log π(ã|s) + H_target)       (H_target = −|A|)
//! y  = r + γ (1 − d) [ min_k Q̄_k(s', ã') − α log π(ã'|s') ],  ã' ~ π(·|s')
//! L(Q_k) = ½ mean (Q_k(s, a) − y)²,  k = 1, 2
//! L(π) = mean( α log π(ã|s) − min_k Q_k(s, ã) )         (with the critics just updated)
//! Q̄_k ← τ Q_k + (1 − τ) Q̄_k
//! ```
//! Threads: the two critics are independent, so each runs on its own core
//! (`rayon::join` of [`serial`] work); the actor's passes run their GEMMs on the pool. Either way a
//! run gives the same bits on any thread count.
//!
//! Checkpoints hold every network, every Adam state, the replay buffer, the env's full state
//! and every random stream, so `--resume` after a `kill -9` continues exactly as the
//! uninterrupted run would (on any thread count). They are written as a new folder, then a
//! pointer file is replaced atomically; the previous checkpoint is deleted only after.

use crate::dataset::Dataset;
use crate::eval::{evaluate_summary, EVAL_SEED_BASE};
use crate::nn::{
    serial, soft_update, strip_prefix, threads::keep_workers_awake, with_prefix, Activation, Adam, AdamConfig,
    GradMode, Init, InputGrad, Mlp, MlpGrads, MlpTape, NnError, PolicySample,
};
use crate::policy::Policy;
use crate::replay_buffer::{Batch, BufferCursor, ReplayBuffer};
use crate::reward::RewardSource;
use crate::store::{self, CheckpointKind, OpenError, RunFolder, Start, StoreError};
use crate::tensorboard::EventLog;
use bicql_envs::rollout::ReturnSummary;
use bicql_envs::{Env, EnvError, EnvSnapshot, LocomotionEnv, Task};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

// ---------------------------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------------------------

/// Every hyperparameter of a SAC run, with SB3 / RL Zoo defaults for MuJoCo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// In JSON every field may be left out (it takes its default); an unknown field is an error.
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Env steps to train for (one gradient update per env step once learning starts).
    pub total_steps: u64,
    /// Env steps of uniform random actions before the first update.
    pub learning_starts: u64,
    /// Replay buffer capacity, in transitions.
    pub buffer_size: usize,
    /// Transitions per gradient update.
    pub batch_size: usize,
    /// Discount factor γ.
    pub gamma: f64,
    /// Polyak coefficient τ of the target critics.
    pub tau: f64,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Adam learning rate of the critics.
    pub critic_lr: f64,
    /// Adam learning rate of log α.
    pub alpha_lr: f64,
    /// Hidden layer widths of actor and critics.
    pub hidden: Vec<usize>,
    /// Tune α toward the target entropy (else α stays `initial_alpha`).
    pub autotune_alpha: bool,
    /// α at the start.
    pub initial_alpha: f64,
    /// Target entropy; `None`: −|A| (SB3's "auto").
    pub target_entropy: Option<f64>,
    /// Evaluate the deterministic policy every this many env steps (0: never).
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Write a checkpoint every this many env steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Write a training-statistics row every this many env steps.
    pub log_every: u64,
    /// Seed of every random stream of the run.
    pub seed: u64,
    /// The fraction of every update batch drawn uniformly from the demonstrations' expert
    /// transitions (`round(share × batch_size)` rows; the rest from the replay buffer), paid the
    /// run's own reward, never the true one: RLPD/SQIL-style symmetric sampling. An evaluator
    /// option, never the default (0): it puts the expert's actions into the agent's learning, so
    /// a run with it measures the reward *and* the demonstrations, not the reward alone. Needs
    /// demonstrations ([`train_with_demonstrations`]). Left out of `config.json` when 0, so
    /// the files of runs without it are unchanged.
    #[serde(skip_serializing_if = "is_zero")]
    pub demonstration_share: f64,
    /// DAC's absorbing-state wrapper (Kostrikov et al. 2019): the critics (and the reward) see
    /// the state with one more entry, an indicator 0 for every real state; a terminal transition
    /// leads to the absorbing state (zeros, indicator 1) instead of ending the bootstrap, and the
    /// absorbing state leads to itself (action 0) with the reward's own value, so the agent
    /// bootstraps through the end of an episode ([`store_transition`]). The actor takes the real
    /// state (zeros at the absorbing one), so its policy folder is like any other. Needs a reward
    /// that takes the indicator ([`RewardSource::takes_absorbing_indicator`]: DAC's discriminator
    /// with absorbing states); not with `demonstration_share`. Off by default, and left out of
    /// `config.json` when off, so earlier runs' files are unchanged.
    #[serde(skip_serializing_if = "is_false")]
    pub absorbing_states: bool,
    /// A policy folder the actor starts from in place of its random initialisation (the same
    /// sizes as `hidden`); the buffer still starts with `learning_starts` uniform actions, so
    /// the critics see failures as well as the policy's own behaviour (a critic that has seen
    /// only an expert's steps extrapolates freely and the actor follows it away at once). A
    /// diagnostic — does SAC stay at a given policy under a reward, or leave it? — never a
    /// default: it puts that policy's behaviour into the run. Measured (docs/results.md, session
    /// 22): started from the Walker2d expert with a 20k-update [`SacConfig::actor_warmup`], SAC
    /// falls within 10k updates of the actor's release on the true reward as on a learned one
    /// (naive fine-tuning's known collapse), so alone it does not tell a reward that holds the
    /// expert from one that does not. Left out of `config.json` when absent, so the files of runs
    /// without it are unchanged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_policy: Option<PathBuf>,
    /// Updates after `learning_starts` in which the actor stays as it is while the critics learn
    /// and α tunes to its entropy, so that fresh critics learn the initial policy's values (and
    /// α leaves its initial value) before the actor follows them. 0 (the default, left out of
    /// `config.json`): the actor learns from the first update.
    #[serde(skip_serializing_if = "is_zero_u64")]
    pub actor_warmup: u64,
}

fn is_zero_u64(x: &u64) -> bool {
    *x == 0
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_false(x: &bool) -> bool {
    !*x
}

/// The absorbing state of [`SacConfig::absorbing_states`] for `obs_dim` observations: zeros,
/// then the indicator 1.
pub fn absorbing_state(obs_dim: usize) -> Vec<f64> {
    let mut s = vec![0.0; obs_dim + 1];
    s[obs_dim] = 1.0;
    s
}

/// Stores the env transition `(obs, action, r, next_obs)` in `buffer`. Without `absorbing`, as
/// it is (a terminal transition ends the bootstrap: `terminated` is its flag; a time-out is not
/// terminal). With `absorbing` ([`SacConfig::absorbing_states`]), each state gets the indicator
/// 0, and a terminal transition is stored as two non-terminal ones: `(s, a, r, s_abs)` and
/// `(s_abs, 0, r_abs, s_abs)`, with `r_abs` what `reward` pays the absorbing state.
///
/// ```
/// use bicql_core::replay_buffer::ReplayBuffer;
/// use bicql_core::reward::EnvReward;
/// use bicql_core::sac::store_transition;
/// let mut buffer = ReplayBuffer::new(3, 1, 10); // 2 observations + the indicator
/// store_transition(&mut buffer, true, &[0.5, 0.5], &[0.1], 1.0, &[0.6, 0.6], true, &mut EnvReward);
/// assert_eq!(buffer.len(), 2); // the step into the absorbing state, and its self-loop
/// ```
#[allow(clippy::too_many_arguments)]
pub fn store_transition(
    buffer: &mut ReplayBuffer,
    absorbing: bool,
    obs: &[f64],
    action: &[f64],
    r: f64,
    next_obs: &[f64],
    terminated: bool,
    reward: &mut dyn RewardSource,
) {
    if !absorbing {
        buffer.push(obs, action, r, next_obs, terminated);
        return;
    }
    let real = |o: &[f64]| o.iter().copied().chain([0.0]).collect::<Vec<f64>>();
    if terminated {
        let end = absorbing_state(obs.len());
        buffer.push(&real(obs), action, r, &end, false);
        let zero = vec![0.0; action.len()];
        let r_end = reward.reward(&end, &zero, &end, 0.0);
        buffer.push(&end, &zero, r_end, &end, false);
    } else {
        buffer.push(&real(obs), action, r, &real(next_obs), false);
    }
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig {
            total_steps: 1_000_000,
            learning_starts: 10_000,
            buffer_size: 1_000_000,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            hidden: vec![256, 256],
            autotune_alpha: true,
            initial_alpha: 1.0,
            target_entropy: None,
            eval_every: 10_000,
            eval_episodes: 10,
            checkpoint_every: 50_000,
            log_every: 1_000,
            seed: 0,
            demonstration_share: 0.0,
            absorbing_states: false,
            initial_policy: None,
            actor_warmup: 0,
        }
    }
}

impl SacConfig {
    /// SAC on a task ([`SacConfig::preset`]) at a compute budget: 30k env steps (quick), the
    /// task's [`default_env_steps`] (default: the main job's agent), 1M (full, the paper's).
    ///
    /// ```
    /// use bicql_core::{budget::Budget, sac::SacConfig};
    /// use bicql_envs::Task;
    /// assert_eq!(SacConfig::for_budget(Budget::Default, Task::Hopper).total_steps, 300_000);
    /// assert_eq!(SacConfig::for_budget(Budget::Default, Task::Ant).total_steps, 900_000);
    /// assert_eq!(SacConfig::for_budget(Budget::Full, Task::Ant).total_steps, 1_000_000);
    /// ```
    pub fn for_budget(budget: crate::budget::Budget, task: Task) -> SacConfig {
        use crate::budget::Budget;
        let base = SacConfig::preset(task);
        match budget {
            Budget::Quick => SacConfig {
                total_steps: 30_000,
                learning_starts: 5_000,
                eval_every: 5_000,
                checkpoint_every: 10_000,
                ..base
            },
            Budget::Default => {
                SacConfig { total_steps: default_env_steps(task), eval_every: 10_000, checkpoint_every: 50_000, ..base }
            }
            Budget::Full => SacConfig { total_steps: 1_000_000, ..base },
        }
    }
}

/// The default budget's env steps for SAC on a task: the steps SAC needs on the task's **true**
/// reward to reach the expert, so that a learned reward is measured by an evaluator that could
/// reach the expert at all. The first multiple of 100k env steps from which on SAC on the true
/// reward (the same SAC) scored ≥ 90 % of the way from the random policy to the expert in every
/// later row, and never fewer than 300k ([`crate::experts::budget_rule`] over the task's
/// [`crate::experts::budget_runs`]: the mean of three shipped control runs at other seeds,
/// `assets/policies/<task>/controls/`, where there are three, else the shipped expert's own run,
/// `training_evals.csv`, one seed; `bicql reach --task T [--run DIR]...` prints the rule over
/// other runs): Hopper 300k (the expert's run: ≥ 90 from 150k), Walker2d 1M (three controls,
/// seeds 1–3: mean 70.4 at 400k, 94.9 at 800k, 84.5 at 900k, 91.1 at 1M; the expert's run alone
/// read 400k, first at 370k, the default until session 19), HalfCheetah 400k (340k),
/// Ant 900k (first at 630k; its run wavers between 75 and 83 from 500k to 800k). Until session 10
/// the default was 300k for every task, where SAC on the true reward scores 75.5 (Walker2d), 83.7
/// (HalfCheetah) and 16.2 (Ant); Ant's was 500k in session 10, against the expert shipped then
/// (its step 630k, 4657.8; re-chosen at step 940k, 5351.0, in session 11, which moved the bar).
///
/// ```
/// use bicql_core::sac::default_env_steps;
/// use bicql_envs::Task;
/// let steps = [Task::Hopper, Task::Walker2d, Task::HalfCheetah, Task::Ant].map(default_env_steps);
/// assert_eq!(steps, [300_000, 1_000_000, 400_000, 900_000]);
/// ```
pub fn default_env_steps(task: Task) -> u64 {
    match task {
        Task::Hopper => 300_000,
        Task::Walker2d => 1_000_000,
        Task::HalfCheetah => 400_000,
        Task::Ant => 900_000,
    }
}

impl SacConfig {
    /// RL Zoo's SAC settings for a task (its MuJoCo entries are SB3's defaults with
    /// `learning_starts` 10,000, which is what [`SacConfig::default`] holds for all four).
    pub fn preset(task: Task) -> SacConfig {
        match task {
            Task::HalfCheetah | Task::Hopper | Task::Walker2d | Task::Ant => SacConfig::default(),
        }
    }

    /// Checks the values make sense, naming the field that does not.
    pub fn validate(&self) -> Result<(), SacError> {
        let bad = |field: &str, why: &str| Err(SacError::Config(format!("{field}: {why}")));
        if self.total_steps == 0 {
            return bad("total_steps", "must be at least 1");
        }
        if self.batch_size == 0 || self.buffer_size == 0 {
            return bad("batch_size/buffer_size", "must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", "must lie in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return bad("tau", "must lie in [0, 1]");
        }
        for (field, lr) in [("actor_lr", self.actor_lr), ("critic_lr", self.critic_lr), ("alpha_lr", self.alpha_lr)] {
            if !(lr.is_finite() && lr > 0.0) {
                return bad(field, "must be a positive number");
            }
        }
        if !(self.initial_alpha.is_finite() && self.initial_alpha > 0.0) {
            return bad("initial_alpha", "must be a positive number");
        }
        if let Some(why) = crate::nn::hidden_problem(&self.hidden) {
            return bad("hidden", &why);
        }
        if let Some(why) = crate::nn::batch_problem(self.batch_size) {
            return bad("batch_size", &why);
        }
        if self.eval_every > 0 && self.eval_episodes == 0 {
            return bad("eval_episodes", "must be at least 1 when eval_every > 0");
        }
        if self.log_every == 0 {
            return bad("log_every", "must be at least 1");
        }
        let share = self.demonstration_share;
        if !(share.is_finite() && (0.0..1.0).contains(&share)) {
            return bad("demonstration_share", "must lie in [0, 1) (0: no demonstrations in the batches)");
        }
        let rows = self.demonstration_rows();
        if share > 0.0 && rows == 0 {
            return bad(
                "demonstration_share",
                &format!(
                    "{share} of a batch of {} rounds to no row; use at least {}",
                    self.batch_size,
                    0.5 / self.batch_size as f64
                ),
            );
        }
        if self.absorbing_states && share > 0.0 {
            return bad("absorbing_states", "cannot be combined with demonstration_share (set one of them)");
        }
        if share > 0.0 && rows >= self.batch_size {
            return bad(
                "demonstration_share",
                &format!("{share} of a batch of {} leaves no row for the replay buffer", self.batch_size),
            );
        }
        Ok(())
    }

    /// Rows of every update batch drawn from the demonstrations:
    /// `round(demonstration_share × batch_size)` (0 by default).
    ///
    /// ```
    /// use bicql_core::sac::SacConfig;
    /// assert_eq!(SacConfig::default().demonstration_rows(), 0);
    /// assert_eq!(SacConfig { demonstration_share: 0.25, ..SacConfig::default() }.demonstration_rows(), 64);
    /// ```
    pub fn demonstration_rows(&self) -> usize {
        (self.demonstration_share * self.batch_size as f64).round() as usize
    }
}

/// Why a SAC run stopped.
#[derive(Debug, Error)]
pub enum SacError {
    /// A value of the [`SacConfig`] is out of range ([`SacConfig::validate`]; the message names
    /// the field).
    #[error("invalid SAC configuration: {0}")]
    Config(String),
    /// The env could not be made, stepped, reset or restored from the checkpoint's snapshot, or
    /// an evaluation episode failed (a MuJoCo error or blow-up).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The output folder is locked by another process, or a log, policy, checkpoint or summary
    /// could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The networks could not be built, or an optimiser's state does not fit them (also from an
    /// online reward's learning step).
    #[error(transparent)]
    Nn(#[from] NnError),
    /// A loss, α, the mean Q, an online reward's statistic, or (at a log row) a network weight is
    /// not finite.
    #[error("training diverged at env step {step}: {what} is not finite; the last good checkpoint is {checkpoint}")]
    Diverged {
        /// The env step (from 1) at which it was found.
        step: u64,
        /// What was not finite, e.g. `critic loss` or `a network weight`.
        what: String,
        /// The latest complete checkpoint's folder, or `none (no checkpoint was written yet)`.
        checkpoint: String,
    },
    /// A start was refused ([`OpenError::Refused`]: a resume without a checkpoint or of another
    /// format or configuration; a fresh start over a run is `StoreError::Occupied`), or the checkpoint is of another task
    /// or reward, or its tensors or state do not fit the learner, the buffer or the online reward.
    #[error("cannot resume from {dir}: {why}")]
    Resume {
        /// The output folder, or the checkpoint's folder.
        dir: PathBuf,
        /// Why.
        why: String,
    },
    /// The demonstrations given for [`SacConfig::demonstration_share`] cannot serve: another
    /// task's sizes, no expert transition, non-finite numbers.
    #[error("the demonstrations {name}: {why}")]
    Demonstrations {
        /// The dataset, as [`Demonstrations::name`] calls it (its file).
        name: String,
        /// What is wrong.
        why: String,
    },
}

impl From<OpenError> for SacError {
    fn from(e: OpenError) -> Self {
        match e {
            OpenError::Store(e) => SacError::Store(e),
            OpenError::Refused { dir, why } => SacError::Resume { dir, why },
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The learner
// ---------------------------------------------------------------------------------------------

/// One critic with its target and the buffers of its passes.
#[derive(Debug, Clone)]
struct Critic {
    net: Mlp,
    target: Mlp,
    tape: MlpTape,
    target_tape: MlpTape,
    grads: MlpGrads,
}

impl Critic {
    fn new(sizes: &[usize], rng: &mut ChaCha8Rng) -> Result<Critic, NnError> {
        let net = Mlp::new(sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, rng)?;
        Ok(Critic {
            target: net.clone(),
            grads: net.zero_grads(),
            net,
            tape: MlpTape::default(),
            target_tape: MlpTape::default(),
        })
    }
}

/// Runs `f` on both critics, each on its own thread with serial nn work.
fn both<R: Send>(critics: &mut [Critic; 2], f: impl Fn(&mut Critic) -> R + Sync) -> [R; 2] {
    let [c1, c2] = critics;
    let (r1, r2) = rayon::join(|| serial(|| f(c1)), || serial(|| f(c2)));
    [r1, r2]
}

/// Writes `[obs; actions]` column by column into a critic's input buffer.
fn fill_state_action(input: &mut DMatrix<f32>, obs: &DMatrix<f32>, actions: &DMatrix<f32>) {
    let o = obs.nrows();
    input.rows_mut(0, o).copy_from(obs);
    input.rows_mut(o, actions.nrows()).copy_from(actions);
}

/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// ½ mean (Q_k − y)², summed over the two critics.
    pub critic_loss: f64,
    /// mean (α log π(ã|s) − min_k Q_k(s, ã)), through the critics just updated.
    pub actor_loss: f64,
    /// The entropy coefficient α the update used (before its own step on log α).
    pub alpha: f64,
    /// −mean log π(ã|s).
    pub entropy: f64,
    /// mean Q_1(s, a) on the batch.
    pub q_mean: f64,
}

/// SAC's networks, optimisers and scratch buffers.
#[derive(Debug, Clone)]
pub struct SacLearner {
    /// The actor π, a tanh-squashed Gaussian policy (what `policy/` saves).
    pub actor: Policy,
    critics: [Critic; 2],
    state: LearnerState,
    target_entropy: f64,
    gamma: f32,
    tau: f32,
    autotune: bool,
    // Scratch, reused every update.
    actor_tape: MlpTape,
    actor_next_tape: MlpTape,
    actor_grads: MlpGrads,
    sample: PolicySample,
    next_sample: PolicySample,
    targets: DMatrix<f32>,
    d_head: DMatrix<f32>,
    d_action: DMatrix<f32>,
    d_log_prob: DMatrix<f32>,
}

/// What of the learner a checkpoint holds besides its networks: every optimiser's moments and
/// log α.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LearnerState {
    actor_adam: Adam,
    critic_adams: [Adam; 2],
    alpha_adam: Adam,
    log_alpha: f32,
}

impl SacLearner {
    /// Fresh networks for `obs_dim`/`act_dim`, initialised from `seed` (actor first, then the
    /// two critics).
    pub fn new(
        task: &str,
        obs_dim: usize,
        act_dim: usize,
        config: &SacConfig,
        seed: u64,
    ) -> Result<SacLearner, NnError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let actor = Policy::new(task, obs_dim, act_dim, &config.hidden, &mut rng)?;
        // With absorbing states the critics also take the indicator.
        let critic_in = obs_dim + usize::from(config.absorbing_states) + act_dim;
        let critic_sizes: Vec<usize> =
            std::iter::once(critic_in).chain(config.hidden.iter().copied()).chain([1]).collect();
        let critics = [Critic::new(&critic_sizes, &mut rng)?, Critic::new(&critic_sizes, &mut rng)?];
        let adam = |lr| Adam::new(AdamConfig { lr, ..AdamConfig::default() });
        Ok(SacLearner {
            actor_grads: actor.net.zero_grads(),
            actor,
            critics,
            state: LearnerState {
                actor_adam: adam(config.actor_lr),
                critic_adams: [adam(config.critic_lr), adam(config.critic_lr)],
                alpha_adam: adam(config.alpha_lr),
                log_alpha: config.initial_alpha.ln() as f32,
            },
            target_entropy: config.target_entropy.unwrap_or(-(act_dim as f64)),
            gamma: config.gamma as f32,
            tau: config.tau as f32,
            autotune: config.autotune_alpha,
            actor_tape: MlpTape::default(),
            actor_next_tape: MlpTape::default(),
            sample: PolicySample::default(),
            next_sample: PolicySample::default(),
            targets: DMatrix::zeros(1, 0),
            d_head: DMatrix::zeros(0, 0),
            d_action: DMatrix::zeros(0, 0),
            d_log_prob: DMatrix::zeros(0, 0),
        })
    }

    /// The entropy coefficient α.
    pub fn alpha(&self) -> f64 {
        (self.state.log_alpha as f64).exp()
    }

    /// Multiply-add flops (×2) of one update at `batch`, counting only the GEMMs.
    pub fn update_flops(&self, batch: usize) -> f64 {
        let actor = &self.actor.net;
        let q = &self.critics[0].net;
        let actor_passes = 2.0 * actor.forward_flops(batch) + actor.backward_flops(batch, InputGrad::Skip);
        let critic_passes = 2.0
            * (q.forward_flops(batch) * 3.0 // target, critic step, actor step
                + q.backward_flops(batch, InputGrad::Skip) // critic step
                + q.input_grad_flops(batch)); // actor step: dQ/dã only
        actor_passes + critic_passes
    }

    /// One gradient update on `batch` (its `rewards` row is the reward learned from).
    ///
    /// The pool's other worker is kept awake for the update ([`keep_workers_awake`]): its joins
    /// follow short serial stretches, and waking a parked worker costs as much as a critic pass.
    pub fn update(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> Result<UpdateStats, NnError> {
        keep_workers_awake(|| self.update_awake(batch, rng, true))
    }

    /// [`SacLearner::update`] without the actor's step: the critics learn and α tunes to the
    /// actor's entropy, the actor stays as it is (the same random draws as a full update). For
    /// [`SacConfig::actor_warmup`].
    pub fn update_critics(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> Result<UpdateStats, NnError> {
        keep_workers_awake(|| self.update_awake(batch, rng, false))
    }

    /// The actor's weights (and its card's log-std range) replaced by `policy`'s, which must have
    /// the same sizes ([`SacConfig::initial_policy`]).
    pub fn start_from(&mut self, policy: &Policy) -> Result<(), String> {
        let sizes = |p: &Policy| p.net.named_tensors().iter().map(|t| t.shape.clone()).collect::<Vec<_>>();
        if sizes(policy) != sizes(&self.actor) {
            return Err(format!(
                "the policy's layers are {:?}, the actor's {:?} (set `hidden` to the policy's)",
                sizes(policy),
                sizes(&self.actor)
            ));
        }
        self.actor = policy.clone();
        self.actor_grads = self.actor.net.zero_grads();
        Ok(())
    }

    fn update_awake(&mut self, batch: &Batch, rng: &mut ChaCha8Rng, actor: bool) -> Result<UpdateStats, NnError> {
        let n = batch.len();
        let inv_n = 1.0 / n as f32;
        let (o, a) = (batch.obs.nrows(), batch.actions.nrows());

        // The actor's passes on s and s', side by side (one per thread; drawn from in this order).
        // With absorbing states the actor sees the states without their indicator.
        let net = &self.actor.net;
        let actor_dim = self.actor.card.obs_dim;
        let without_indicator = |m: &DMatrix<f32>| m.rows(0, actor_dim).clone_owned();
        let (obs_cut, next_cut);
        let (actor_obs, actor_next) = if o == actor_dim {
            (&batch.obs, &batch.next_obs)
        } else {
            (obs_cut, next_cut) = (without_indicator(&batch.obs), without_indicator(&batch.next_obs));
            (&obs_cut, &next_cut)
        };
        let (head, next_head) = rayon::join(
            || serial(|| net.forward(actor_obs, &mut self.actor_tape)),
            || serial(|| net.forward(actor_next, &mut self.actor_next_tape)),
        );

        // ã ~ π(·|s) (used by the α loss and, after the critic step, the actor loss) and ã' ~ π(·|s') (the
        // target): the noise drawn in this order, the squashing of each on its own thread.
        let policy_head = &self.actor.head;
        policy_head.draw_noise(n, rng, &mut self.sample);
        policy_head.draw_noise(n, rng, &mut self.next_sample);
        let (sample, next_sample) = (&mut self.sample, &mut self.next_sample);
        rayon::join(|| policy_head.sample_drawn(head, sample), || policy_head.sample_drawn(next_head, next_sample));
        let mean_log_prob = self.sample.log_prob.iter().map(|&l| l as f64).sum::<f64>() / n as f64;
        let alpha = self.state.log_alpha.exp();

        // L(log α) = −log α · mean(log π + H_target): d/dlog α = −mean(log π + H_target).
        if self.autotune {
            let grad = [-(mean_log_prob + self.target_entropy) as f32];
            self.state.alpha_adam.step([std::slice::from_mut(&mut self.state.log_alpha)], [grad.as_slice()])?;
        }

        // y = r + γ (1 − d) [min_k Q̄_k(s', ã') − α log π(ã'|s')],  ã' ~ π(·|s').
        let next_actions = &self.next_sample.action;
        let next_q = both(&mut self.critics, |c| {
            fill_state_action(c.target.input_mut(&mut c.target_tape, n), &batch.next_obs, next_actions);
            c.target.forward_tape(&mut c.target_tape).clone()
        });
        self.targets = DMatrix::from_fn(1, n, |_, j| {
            let soft_value = next_q[0][j].min(next_q[1][j]) - alpha * self.next_sample.log_prob[j];
            batch.rewards[j] + self.gamma * (1.0 - batch.terminals[j]) * soft_value
        });

        // L(Q_k) = ½ mean (Q_k(s, a) − y)²: one critic (and its optimiser) per thread.
        let ([c1, c2], [adam1, adam2]) = (&mut self.critics, &mut self.state.critic_adams);
        let targets = &self.targets;
        let (first, second) = rayon::join(
            || serial(|| critic_step(c1, adam1, batch, targets, inv_n)),
            || serial(|| critic_step(c2, adam2, batch, targets, inv_n)),
        );
        let ((loss1, q_mean), (loss2, _)) = (first?, second?);
        // (Held during the actor's warm-up: no actor step, and its loss is not measured.)
        let actor_loss = if actor { self.actor_step(batch, alpha, o, a, inv_n)? } else { 0.0 };

        // Q̄_k ← τ Q_k + (1 − τ) Q̄_k.
        let tau = self.tau;
        both(&mut self.critics, |c| soft_update(&mut c.target, &c.net, tau));

        Ok(UpdateStats { critic_loss: loss1 + loss2, actor_loss, alpha: alpha as f64, entropy: -mean_log_prob, q_mean })
    }

    /// The actor's step of an update, through the critics just updated: its loss.
    fn actor_step(&mut self, batch: &Batch, alpha: f32, o: usize, a: usize, inv_n: f32) -> Result<f64, NnError> {
        let n = batch.len();
        // L(π) = mean(α log π(ã|s) − min_k Q_k(s, ã)), through the updated critics.
        let actions = &self.sample.action;
        let q_pi = both(&mut self.critics, |c| {
            fill_state_action(c.net.input_mut(&mut c.tape, n), &batch.obs, actions);
            c.net.forward_tape(&mut c.tape).clone()
        });
        let first_is_min: Vec<bool> = (0..n).map(|j| q_pi[0][j] <= q_pi[1][j]).collect();
        let actor_loss =
            (0..n).map(|j| (alpha * self.sample.log_prob[j] - q_pi[0][j].min(q_pi[1][j])) as f64).sum::<f64>()
                / n as f64;
        // dL/dQ_k = −1/n where critic k is the minimum; the gradient reaches ã through its input.
        let [c1, c2] = &mut self.critics;
        let mask = &first_is_min;
        let (g1, g2) = rayon::join(
            || serial(|| critic_action_grad(c1, mask, true, o, a, inv_n)),
            || serial(|| critic_action_grad(c2, mask, false, o, a, inv_n)),
        );
        self.d_action = g1 + g2;
        self.d_log_prob = DMatrix::from_element(1, n, alpha * inv_n);
        self.d_head = DMatrix::zeros(self.actor.head.head_dim(), n);
        self.actor.head.backward(&self.sample, &self.d_action, &self.d_log_prob, &mut self.d_head);
        self.actor.net.backward(
            &mut self.actor_tape,
            &self.d_head,
            &mut self.actor_grads,
            GradMode::Overwrite,
            InputGrad::Skip,
        );
        self.state.actor_adam.step_mlp(&mut self.actor.net, &self.actor_grads)?;
        Ok(actor_loss)
    }

    /// Whether every parameter is finite.
    pub fn is_finite(&self) -> bool {
        let nets = [
            &self.actor.net,
            &self.critics[0].net,
            &self.critics[1].net,
            &self.critics[0].target,
            &self.critics[1].target,
        ];
        self.state.log_alpha.is_finite() && nets.iter().all(|net| net.params().all(|p| p.iter().all(|x| x.is_finite())))
    }

    /// Every network's tensors under stable names: `actor.`, `q1.`, `q2.`, `q1_target.`, `q2_target.`.
    fn named_tensors(&self) -> Vec<crate::nn::NamedTensor> {
        let mut out = with_prefix("actor", self.actor.net.named_tensors());
        for (k, c) in self.critics.iter().enumerate() {
            out.extend(with_prefix(&format!("q{}", k + 1), c.net.named_tensors()));
            out.extend(with_prefix(&format!("q{}_target", k + 1), c.target.named_tensors()));
        }
        out
    }

    /// Takes a checkpoint's networks and optimiser state.
    fn restore(&mut self, tensors: &[crate::nn::NamedTensor], state: LearnerState) -> Result<(), NnError> {
        self.actor.net.load_named_tensors(&strip_prefix("actor", tensors))?;
        for (k, c) in self.critics.iter_mut().enumerate() {
            c.net.load_named_tensors(&strip_prefix(&format!("q{}", k + 1), tensors))?;
            c.target.load_named_tensors(&strip_prefix(&format!("q{}_target", k + 1), tensors))?;
        }
        self.state = state;
        Ok(())
    }
}

/// One critic's step on `L(Q) = ½ mean (Q(s, a) − y)²` (`dL/dQ = (Q − y)/n`); returns the loss
/// and mean Q(s, a).
fn critic_step(
    c: &mut Critic,
    adam: &mut Adam,
    batch: &Batch,
    targets: &DMatrix<f32>,
    inv_n: f32,
) -> Result<(f64, f64), NnError> {
    let n = batch.len();
    fill_state_action(c.net.input_mut(&mut c.tape, n), &batch.obs, &batch.actions);
    let q = c.net.forward_tape(&mut c.tape);
    let q_mean = q.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let loss = q.iter().zip(targets.iter()).map(|(&q, &y)| 0.5 * ((q - y) as f64).powi(2)).sum::<f64>() / n as f64;
    let d_q = (q - targets) * inv_n;
    c.net.output_grad_mut(&mut c.tape).copy_from(&d_q);
    c.net.backward_tape(&mut c.tape, &mut c.grads, GradMode::Overwrite, InputGrad::Skip);
    adam.step_mlp(&mut c.net, &c.grads)?;
    Ok((loss, q_mean))
}

/// Backward of the actor loss through one critic: its share of `dL/dã` (`act_dim × n`).
fn critic_action_grad(
    c: &mut Critic,
    first_is_min: &[bool],
    is_first: bool,
    o: usize,
    a: usize,
    inv_n: f32,
) -> DMatrix<f32> {
    let n = first_is_min.len();
    let d_q = DMatrix::from_fn(1, n, |_, j| if first_is_min[j] == is_first { -inv_n } else { 0.0 });
    c.net.output_grad_mut(&mut c.tape).copy_from(&d_q);
    // The actor step moves π only: the critic's parameter gradients are not computed.
    c.net.backward_tape(&mut c.tape, &mut c.grads, GradMode::Skip, InputGrad::Compute);
    c.tape.input_grad().expect("input gradient was requested").rows(o, a).into_owned()
}

// ---------------------------------------------------------------------------------------------
// The training loop
// ---------------------------------------------------------------------------------------------

/// How [`train`] is to run.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Continue from the latest checkpoint in the output folder.
    pub resume: bool,
    /// Stop (as if killed) after this env step, having written whatever falls due at it.
    pub stop_at: Option<u64>,
}

/// The demonstrations whose expert transitions fill [`SacConfig::demonstration_share`] of every
/// update batch ([`train_with_demonstrations`]).
///
/// Only `observations`, `actions`, `next_observations`, `terminals` (time-outs are not terminal)
/// and the expert mask are read: the rows are paid the run's own [`RewardSource`], computed once
/// at the start of training, never the file's true `rewards`.
#[derive(Debug, Clone, Copy)]
pub struct Demonstrations<'a> {
    /// The dataset; its expert transitions (`is_expert`) are the ones sampled.
    pub data: &'a Dataset,
    /// What errors call it: its file, typically.
    pub name: &'a str,
}

/// The demonstrations as SAC samples them: their expert transitions with the run's rewards, in
/// a replay buffer of their own (never overwritten, never checkpointed: rebuilt at every start).
struct DemonstrationRows {
    buffer: ReplayBuffer,
    /// Rows of every batch they fill: its last ones.
    rows: usize,
    /// What the loop state records, so a resume with other demonstrations is refused.
    fingerprint: String,
}

impl DemonstrationRows {
    /// The demonstrations' expert transitions paid by `reward`, when `config` mixes them in
    /// (`None` with a share of 0: then nothing is read and `reward` is not called). Each expert
    /// episode is paid as an episode ([`RewardSource::episode_start`], then
    /// [`RewardSource::reward`] per transition in order, with a true reward of 0 the learner
    /// never sees), and the reward is left at an episode start, so a reward with a per-episode
    /// state (the occupancy gate) pays the agent's first episode as if they had not been paid.
    fn prepare(
        task: Task,
        config: &SacConfig,
        demonstrations: Option<Demonstrations<'_>>,
        reward: &mut dyn RewardSource,
    ) -> Result<Option<DemonstrationRows>, SacError> {
        let rows = config.demonstration_rows();
        if rows == 0 {
            return Ok(None);
        }
        let Some(Demonstrations { data, name }) = demonstrations else {
            return Err(SacError::Config(format!(
                "demonstration_share: {} needs demonstrations to draw from; pass them (`bicql sac \
                 --demonstrations FILE.hdf5`), or set demonstration_share to 0",
                config.demonstration_share
            )));
        };
        let refuse = |why: String| SacError::Demonstrations { name: name.into(), why };
        let (o, a) = (data.obs_dim, data.act_dim);
        if (o, a) != (task.observation_dim(), task.action_dim()) {
            return Err(refuse(format!(
                "observations have {o} entries and actions {a}, but {} has {} and {}",
                task.gym_id(),
                task.observation_dim(),
                task.action_dim()
            )));
        }
        let expert = data.is_expert.iter().filter(|&&e| e).count();
        if expert == 0 {
            return Err(refuse("no transition is marked as expert (infos/is_expert)".into()));
        }
        let finite = |i: usize| data.obs(i).iter().chain(data.action(i)).chain(data.next_obs(i)).all(|x| x.is_finite());
        if let Some(i) = (0..data.len()).find(|&i| data.is_expert[i] && !finite(i)) {
            return Err(refuse(format!("expert transition {i} holds a number that is not finite")));
        }
        let mut buffer = ReplayBuffer::new(o, a, expert);
        let mut hash = 0xcbf2_9ce4_8422_2325u64;
        let mut mix = |bits: u32| {
            for byte in bits.to_le_bytes() {
                hash = (hash ^ byte as u64).wrapping_mul(0x0100_0000_01b3);
            }
        };
        let widen = |xs: &[f32]| xs.iter().map(|&x| x as f64).collect::<Vec<f64>>();
        for episode in data.episodes() {
            let mut started = false;
            for i in episode.filter(|&i| data.is_expert[i]) {
                if !started {
                    reward.episode_start();
                    started = true;
                }
                let (obs, action, next) = (widen(data.obs(i)), widen(data.action(i)), widen(data.next_obs(i)));
                let terminal = data.terminals[i];
                let r = reward.reward(&obs, &action, &next, 0.0) + reward.shaping(&obs, &next, terminal, config.gamma);
                buffer.push(&obs, &action, r, &next, terminal);
                data.obs(i).iter().chain(data.action(i)).chain(data.next_obs(i)).for_each(|x| mix(x.to_bits()));
                mix(data.terminals[i] as u32);
            }
        }
        reward.episode_start();
        let fingerprint = format!("{expert} expert transitions, fingerprint {hash:016x}");
        Ok(Some(DemonstrationRows { buffer, rows, fingerprint }))
    }

    /// Fills `batch`: its first columns from the replay buffer (with `replay_rng`), its last
    /// `self.rows` from the demonstrations (with their own stream).
    fn sample_into(&self, replay: &ReplayBuffer, replay_rng: &mut ChaCha8Rng, rng: &mut ChaCha8Rng, batch: &mut Batch) {
        let n = batch.len();
        replay.sample_into_columns(replay_rng, batch, 0..n - self.rows);
        self.buffer.sample_into_columns(rng, batch, n - self.rows..n);
    }
}

/// A snapshot of the run, passed to the progress callback every 100 env steps.
#[derive(Debug, Clone, Serialize)]
pub struct Progress {
    /// Env steps taken, those before a resume included.
    pub step: u64,
    /// Env steps the run is configured for ([`SacConfig::total_steps`]).
    pub total_steps: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Mean true return of the last 10 training episodes.
    pub recent_return: Option<f64>,
    /// The latest evaluation's mean true return.
    pub last_eval: Option<f64>,
    /// Gradient updates per second over the last `log_every` env steps (0 before the first log
    /// row after learning starts).
    pub updates_per_s: f64,
    /// The latest update's statistics (all 0 before learning starts).
    pub stats: UpdateStats,
}

/// What a finished (or stopped) run reports.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SacSummary {
    /// The task's Gymnasium id, e.g. `Hopper-v4`.
    pub task: String,
    /// What the agent was trained on ([`RewardSource::describe`]).
    pub reward: String,
    /// Env steps taken, those before a resume included.
    pub env_steps: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// (env step, mean, std) of the last evaluation.
    pub last_eval: Option<(u64, f64, f64)>,
    /// (env step, mean, std) of the best evaluation.
    pub best_eval: Option<(u64, f64, f64)>,
    /// Wall-clock seconds of the run, those before a resume included.
    pub wall_s: f64,
    /// Gradient updates per second over the last `log_every` env steps.
    pub updates_per_s: f64,
    /// Whether the run reached `total_steps` (false: stopped at [`TrainOptions::stop_at`], with
    /// no `policy/` or `summary.json`).
    pub finished: bool,
}

/// SAC's checkpoints (a resume may change only the number of env steps).
const CHECKPOINT: CheckpointKind<SacConfig> = CheckpointKind {
    learner: "SAC",
    format: 1,
    may_change: "total_steps",
    adopt: |saved, now| saved.total_steps = now.total_steps,
};

/// Everything of the training loop that the run's future depends on (the tensors aside).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LoopState {
    task: Task,
    reward: String,
    step: u64,
    episodes: u64,
    obs: Vec<f64>,
    episode_return: f64,
    episode_learned_return: f64,
    episode_length: u64,
    recent_returns: Vec<f64>,
    env: EnvSnapshot,
    explore_rng: ChaCha8Rng,
    update_rng: ChaCha8Rng,
    replay_rng: ChaCha8Rng,
    buffer: BufferCursor,
    last_eval: Option<(u64, f64, f64)>,
    best_eval: Option<(u64, f64, f64)>,
    wall_s: f64,
    /// An online reward's learning state ([`RewardSource::checkpoint`]); absent for a fixed reward
    /// (and in checkpoints written before online rewards existed, which stay readable).
    #[serde(default)]
    reward_state: Option<serde_json::Value>,
    /// The demonstrations mixed into the batches ([`DemonstrationRows::fingerprint`]) and the
    /// stream their rows are drawn with; both absent without them, so those checkpoints are
    /// written as before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    demonstrations: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    demonstration_rng: Option<ChaCha8Rng>,
}

impl LoopState {
    /// The state of a fresh run whose env was just reset to `obs`.
    fn fresh(
        task: Task,
        config: &SacConfig,
        reward: String,
        obs: Vec<f64>,
        env: &LocomotionEnv,
        buffer: BufferCursor,
        demonstrations: Option<String>,
    ) -> LoopState {
        let stream = |k: u64| ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(k));
        LoopState {
            task,
            reward,
            step: 0,
            episodes: 0,
            obs,
            episode_return: 0.0,
            episode_learned_return: 0.0,
            episode_length: 0,
            recent_returns: Vec::new(),
            env: env.snapshot(),
            explore_rng: stream(1),
            update_rng: stream(2),
            replay_rng: stream(3),
            buffer,
            last_eval: None,
            best_eval: None,
            wall_s: 0.0,
            reward_state: None,
            demonstration_rng: demonstrations.is_some().then(|| stream(4)),
            demonstrations,
        }
    }

    /// Closes the episode that just ended; the next one starts at `obs`.
    fn end_episode(&mut self, obs: Vec<f64>) {
        self.recent_returns.push(self.episode_return);
        if self.recent_returns.len() > 10 {
            self.recent_returns.remove(0);
        }
        self.obs = obs;
        (self.episode_return, self.episode_learned_return, self.episode_length) = (0.0, 0.0, 0);
    }
}

/// Updates and env steps per second, measured between two log rows.
struct Throughput {
    since: Instant,
    updates: u64,
    env_steps: u64,
    /// Updates per second over the last window.
    updates_per_s: f64,
}

impl Throughput {
    /// Ends the window: the rates over it, updates per second first.
    fn lap(&mut self) -> (f64, f64) {
        let seconds = self.since.elapsed().as_secs_f64().max(1e-9);
        self.updates_per_s = self.updates as f64 / seconds;
        let env_steps_per_s = self.env_steps as f64 / seconds;
        (self.since, self.updates, self.env_steps) = (Instant::now(), 0, 0);
        (self.updates_per_s, env_steps_per_s)
    }
}

/// The run's output folder: its checkpoints and its logs.
struct RunFiles {
    folder: RunFolder<SacConfig>,
    /// The same scalars as the CSV logs, for TensorBoard (opened once the start step is known).
    events: Option<EventLog>,
}

const TRAIN_HEADER: &str =
    "step,episodes,recent_return,critic_loss,actor_loss,alpha,entropy,q_mean,updates_per_s,env_steps_per_s,wall_s";
const EVAL_HEADER: &str = "step,mean_return,std_return,mean_length,episodes,wall_s";
const EPISODE_HEADER: &str = "step,episode,true_return,learned_return,length,terminated";

impl RunFiles {
    fn append(&self, file: &str, header: Option<&str>, line: &str) -> Result<(), StoreError> {
        store::append_line(&self.folder.dir().join(file), header, line)
    }

    fn scalars(&self, step: u64, values: &[(&str, f64)]) -> Result<(), StoreError> {
        match &self.events {
            Some(events) => Ok(events.scalars(step, values)?),
            None => Ok(()),
        }
    }

    /// A row of `episodes.csv` for the episode that just ended.
    fn log_episode(&self, state: &LoopState, terminated: bool) -> Result<(), StoreError> {
        let s = state;
        let row = format!(
            "{},{},{},{},{},{terminated}",
            s.step, s.episodes, s.episode_return, s.episode_learned_return, s.episode_length
        );
        self.append("episodes.csv", Some(EPISODE_HEADER), &row)?;
        let values = [
            ("episode/true_return", s.episode_return),
            ("episode/learned_return", s.episode_learned_return),
            ("episode/length", s.episode_length as f64),
        ];
        self.scalars(s.step, &values)
    }

    /// A row of `train.csv` and a `train` line of `log.jsonl`.
    fn log_train(
        &self,
        state: &LoopState,
        stats: &UpdateStats,
        reward_stats: &Option<serde_json::Value>,
        (updates_per_s, env_steps_per_s): (f64, f64),
        wall_s: f64,
    ) -> Result<(), StoreError> {
        let recent = mean(&state.recent_returns);
        let row = format!(
            "{},{},{},{},{},{},{},{},{:.1},{:.1},{:.1}",
            state.step,
            state.episodes,
            recent.map_or(String::new(), |r| r.to_string()),
            stats.critic_loss,
            stats.actor_loss,
            stats.alpha,
            stats.entropy,
            stats.q_mean,
            updates_per_s,
            env_steps_per_s,
            wall_s
        );
        self.append("train.csv", Some(TRAIN_HEADER), &row)?;
        let line = serde_json::json!({"kind": "train", "step": state.step, "episodes": state.episodes,
            "recent_return": recent, "stats": stats, "reward_stats": reward_stats, "updates_per_s": updates_per_s,
            "env_steps_per_s": env_steps_per_s, "wall_s": wall_s});
        self.append("log.jsonl", None, &line.to_string())?;
        let values = [
            ("train/recent_return", recent.unwrap_or(f64::NAN)),
            ("train/critic_loss", stats.critic_loss),
            ("train/actor_loss", stats.actor_loss),
            ("train/alpha", stats.alpha),
            ("train/entropy", stats.entropy),
            ("train/q_mean", stats.q_mean),
            ("perf/updates_per_s", updates_per_s),
            ("perf/env_steps_per_s", env_steps_per_s),
        ];
        self.scalars(state.step, &values)?;
        match (&self.events, reward_stats) {
            (Some(events), Some(reward)) => Ok(events.json_scalars(state.step, "reward", reward)?),
            _ => Ok(()),
        }
    }

    /// A row of `evals.csv` and an `eval` line of `log.jsonl`.
    fn log_eval(&self, step: u64, summary: &ReturnSummary, wall_s: f64) -> Result<(), StoreError> {
        let s = summary;
        let row = format!("{step},{},{},{},{},{wall_s:.1}", s.mean_return, s.std_return, s.mean_length, s.episodes);
        self.append("evals.csv", Some(EVAL_HEADER), &row)?;
        let line = serde_json::json!({"kind": "eval", "step": step, "summary": summary, "wall_s": wall_s});
        self.append("log.jsonl", None, &line.to_string())?;
        let values = [
            ("eval/mean_return", s.mean_return),
            ("eval/std_return", s.std_return),
            ("eval/mean_length", s.mean_length),
        ];
        self.scalars(step, &values)
    }

    /// Drops log rows written after `step` (by a run killed after its last checkpoint; 0: every
    /// row of a run killed before its first), and a torn last line.
    fn truncate_logs(&self, step: u64) -> Result<(), StoreError> {
        for (file, header) in [("train.csv", true), ("evals.csv", true), ("episodes.csv", true), ("log.jsonl", false)] {
            let path = self.folder.dir().join(file);
            let Ok(text) = std::fs::read_to_string(&path) else { continue };
            let keep: Vec<&str> = text
                .lines()
                .enumerate()
                .filter(|(i, line)| {
                    if header && *i == 0 {
                        return true;
                    }
                    let field = if header {
                        line.split(',').next().and_then(|s| s.parse::<u64>().ok())
                    } else {
                        serde_json::from_str::<serde_json::Value>(line).ok().and_then(|v| v["step"].as_u64())
                    };
                    field.is_some_and(|s| s <= step)
                })
                .map(|(_, l)| l)
                .collect();
            let mut out = keep.join("\n");
            out.push('\n');
            store::write_atomic(&path, out.as_bytes())?;
        }
        Ok(())
    }

    /// The error of a run that diverged at `step`, naming the last good checkpoint.
    fn diverged(&self, step: u64, what: String) -> Result<SacError, SacError> {
        let checkpoint = self
            .folder
            .latest_checkpoint()?
            .map_or("none (no checkpoint was written yet)".to_string(), |p| p.display().to_string());
        Ok(SacError::Diverged { step, what, checkpoint })
    }

    /// Writes a checkpoint of everything the run's future depends on.
    fn save_checkpoint(
        &self,
        state: &mut LoopState,
        learner: &SacLearner,
        buffer: &ReplayBuffer,
        env: &LocomotionEnv,
        reward: &dyn RewardSource,
    ) -> Result<(), StoreError> {
        state.env = env.snapshot();
        let (buffer_tensors, cursor) = buffer.to_tensors();
        state.buffer = cursor;
        let mut tensors = learner.named_tensors();
        tensors.extend(buffer_tensors);
        state.reward_state = reward.checkpoint().map(|(reward_tensors, reward_state)| {
            tensors.extend(with_prefix("reward", reward_tensors));
            reward_state
        });
        self.folder.save(state.step, &tensors, &learner.state, state)?;
        Ok(())
    }
}

/// Trains SAC on `task` with the reward from `reward`, writing logs, evaluations, policy
/// snapshots and checkpoints to `out`:
///
/// * `config.json` — the configuration; `train.csv`, `evals.csv`, `episodes.csv`, `log.jsonl`;
/// * `tensorboard/` — the same scalars as TensorBoard event files ([`crate::tensorboard`]);
/// * `policies/step_NNNNNNNNNN/` — the policy at every evaluation; `policy/` — the final one;
/// * `checkpoints/` — the latest checkpoint (`--resume` continues from it);
/// * `summary.json` — what [`SacSummary`] says, at the end.
///
/// A configuration with a [`SacConfig::demonstration_share`] needs demonstrations: see
/// [`train_with_demonstrations`].
pub fn train(
    task: Task,
    config: &SacConfig,
    reward: &mut dyn RewardSource,
    out: &Path,
    options: &TrainOptions,
    progress: &mut dyn FnMut(&Progress),
) -> Result<SacSummary, SacError> {
    train_with_demonstrations(task, config, reward, None, out, options, progress)
}

/// [`train`], with the expert transitions of `demonstrations` filling
/// [`SacConfig::demonstration_share`] of every update batch (the evaluator option of
/// RLPD/SQIL-style symmetric sampling; with a share of 0 they are not read and the run is
/// [`train`]'s, bit for bit).
///
/// Their rewards are computed once, before anything else happens to `reward` (before a
/// checkpoint's reward state is restored, before the first episode starts), with `reward`
/// itself: see [`Demonstrations`]. An online reward that relabels the batch (DAC's
/// discriminator) relabels their rows too. Their rows are drawn with a random stream of their
/// own, held in the checkpoints, so a resume is exact; it must be given the same
/// demonstrations.
pub fn train_with_demonstrations(
    task: Task,
    config: &SacConfig,
    reward: &mut dyn RewardSource,
    demonstrations: Option<Demonstrations<'_>>,
    out: &Path,
    options: &TrainOptions,
    progress: &mut dyn FnMut(&Progress),
) -> Result<SacSummary, SacError> {
    config.validate()?;
    if config.absorbing_states && !reward.takes_absorbing_indicator() {
        return Err(SacError::Config(format!(
            "absorbing_states: {} does not take the absorbing state's indicator (DAC's discriminator with \
             absorbing states does)",
            reward.describe()
        )));
    }
    // Before the folder is opened (a refusal writes nothing) and before anything else uses the
    // reward (its per-episode state is then reset to an episode start).
    let demonstrations = DemonstrationRows::prepare(task, config, demonstrations, reward)?;
    let mut env = task.make()?;
    let (obs_dim, act_dim) = (env.spec().observation_space.dim(), env.spec().action_space.dim());
    let mut learner = SacLearner::new(task.name(), obs_dim, act_dim, config, config.seed)?;
    // (A resumed run's actor comes from its checkpoint instead.)
    if let Some(path) = &config.initial_policy {
        let bad = |e: String| SacError::Config(format!("initial_policy: {}: {e}", path.display()));
        let policy = Policy::load_for(path, task).map_err(|e| bad(e.to_string()))?;
        learner.start_from(&policy).map_err(bad)?;
    }
    // The buffer's states carry the absorbing indicator when there is one.
    let stored_dim = obs_dim + usize::from(config.absorbing_states);
    let mut buffer = ReplayBuffer::new(stored_dim, act_dim, config.buffer_size);
    let mut description = serde_json::json!({ "algorithm": "SAC", "task": task.gym_id(), "reward": reward.describe(),
        "config": config });
    if let Some(d) = &demonstrations {
        description["demonstrations"] = d.fingerprint.clone().into();
    }
    let (folder, start): (_, Start<LearnerState, LoopState>) =
        RunFolder::open(out, options.resume, CHECKPOINT, config, &description)?;
    let mut files = RunFiles { folder, events: None };
    let resumed = matches!(start, Start::Resume(_));
    let mut state = match start {
        Start::Resume(saved) => {
            let dir = saved.dir.clone();
            let state = restore(saved, task, &mut learner, &mut buffer, &mut env, reward)?;
            if state.reward != reward.describe() {
                return Err(SacError::Resume {
                    dir: out.into(),
                    why: format!(
                        "the run trains on {}, not on {}; pass the same reward",
                        state.reward,
                        reward.describe()
                    ),
                });
            }
            let given = demonstrations.as_ref().map(|d| d.fingerprint.clone());
            if state.demonstrations != given || state.demonstration_rng.is_some() != given.is_some() {
                let name = |d: &Option<String>| d.clone().unwrap_or_else(|| "no demonstrations".into());
                return Err(SacError::Resume {
                    dir: out.into(),
                    why: format!(
                        "the run mixes {} into its batches, not {}; pass the same demonstrations",
                        name(&state.demonstrations),
                        name(&given)
                    ),
                });
            }
            files.truncate_logs(state.step)?;
            log::info!("resumed from {} at env step {}", dir.display(), state.step);
            state
        }
        Start::Fresh => {
            // A run killed before its first checkpoint left logs but nothing to resume: start them again.
            files.truncate_logs(0)?;
            let obs = env.reset(Some(config.seed))?;
            reward.episode_start();
            let fingerprint = demonstrations.as_ref().map(|d| d.fingerprint.clone());
            LoopState::fresh(task, config, reward.describe(), obs, &env, buffer.to_tensors().1, fingerprint)
        }
    };
    files.events = Some(EventLog::open(out, resumed.then_some(state.step)).map_err(StoreError::from)?);

    let mut batch = Batch::zeros(stored_dim, act_dim, config.batch_size);
    let mut explore_tape = MlpTape::default();
    let mut explore_sample = PolicySample::default();
    let mut stats = UpdateStats::default();
    let mut reward_stats: Option<serde_json::Value> = None;
    let started = Instant::now();
    let wall_before = state.wall_s;
    let mut throughput = Throughput { since: Instant::now(), updates: 0, env_steps: 0, updates_per_s: 0.0 };
    let stop = options.stop_at.unwrap_or(config.total_steps).min(config.total_steps);

    // On several threads the other workers wait for the updates' joins by spinning, not parked:
    // the env step between two updates is long enough for a parked worker to sleep and too short
    // to pay its wake-up ([`keep_workers_awake`]).
    keep_workers_awake(|| -> Result<(), SacError> {
        while state.step < stop {
            // Act: uniform random before learning starts, then a sample of the current policy.
            let action: Vec<f64> = if state.step < config.learning_starts {
                (0..act_dim).map(|_| state.explore_rng.gen_range(-1.0..1.0)).collect()
            } else {
                let x = DMatrix::from_iterator(obs_dim, 1, state.obs.iter().map(|&v| v as f32));
                let head = learner.actor.net.forward(&x, &mut explore_tape);
                learner.actor.head.sample(head, &mut state.explore_rng, &mut explore_sample);
                explore_sample.action.iter().map(|&a| a as f64).collect()
            };
            let step = env.step(&action)?;
            // What the agent is paid: the reward, and the shaping F = γΦ(s') − Φ(s) of a shaped
            // reward (crate::shaping); the learned return logged per episode is what was paid.
            let r = reward.reward(&state.obs, &action, &step.obs, step.reward)
                + reward.shaping(&state.obs, &step.obs, step.terminated, config.gamma);

            // Store: time-outs are not terminal, the target bootstraps through them (and, with
            // absorbing states, through terminal transitions too).
            let absorbing = config.absorbing_states;
            store_transition(&mut buffer, absorbing, &state.obs, &action, r, &step.obs, step.terminated, reward);
            state.episode_return += step.reward;
            state.episode_learned_return += r;
            state.episode_length += 1;
            state.step += 1;
            throughput.env_steps += 1;
            if step.done() {
                state.episodes += 1;
                files.log_episode(&state, step.terminated)?;
                state.end_episode(env.reset(None)?);
                reward.episode_start();
            } else {
                state.obs = step.obs;
            }

            // Learn: one update per env step once past learning_starts (SB3's `>`).
            if state.step > config.learning_starts {
                // An online reward (DAC's discriminator) steps first, then pays the batch anew.
                if let Some(learned) = reward.learn(&buffer)? {
                    if let Some(bad) = non_finite_field(&learned) {
                        return Err(files.diverged(state.step, format!("the online reward's {bad}"))?);
                    }
                    reward_stats = Some(learned);
                }
                // Sample: from the replay buffer, and the last rows from the demonstrations when they
                // are mixed in; an online reward then pays every row anew, theirs included.
                match (&demonstrations, &mut state.demonstration_rng) {
                    (Some(d), Some(rng)) => d.sample_into(&buffer, &mut state.replay_rng, rng, &mut batch),
                    _ => buffer.sample_into(&mut state.replay_rng, &mut batch),
                }
                reward.relabel(&mut batch);
                stats = if state.step > config.learning_starts + config.actor_warmup {
                    learner.update(&batch, &mut state.update_rng)?
                } else {
                    learner.update_critics(&batch, &mut state.update_rng)?
                };
                throughput.updates += 1;
                let values = [stats.critic_loss, stats.actor_loss, stats.alpha, stats.q_mean];
                if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
                    let what = ["critic loss", "actor loss", "alpha", "Q"][bad].to_string();
                    return Err(files.diverged(state.step, what)?);
                }
            }

            // Log: training statistics every log_every env steps.
            let now_wall = wall_before + started.elapsed().as_secs_f64();
            if state.step % config.log_every == 0 {
                let rates = throughput.lap();
                if !learner.is_finite() {
                    return Err(files.diverged(state.step, "a network weight".into())?);
                }
                files.log_train(&state, &stats, &reward_stats, rates, now_wall)?;
            }

            // Eval: the deterministic policy's true return, and a snapshot of it.
            if config.eval_every > 0 && state.step % config.eval_every == 0 {
                let summary = evaluate_summary(&learner.actor, task, config.eval_episodes, EVAL_SEED_BASE)?;
                let entry = (state.step, summary.mean_return, summary.std_return);
                state.last_eval = Some(entry);
                if state.best_eval.is_none_or(|b| summary.mean_return > b.1) {
                    state.best_eval = Some(entry);
                }
                files.log_eval(state.step, &summary, now_wall)?;
                let mut snapshot = learner.actor.clone();
                annotate(&mut snapshot, &state, config, Some(&summary));
                snapshot.save(&out.join("policies").join(format!("step_{:010}", state.step)))?;
            }
            if state.step % 100 == 0 {
                progress(&Progress {
                    step: state.step,
                    total_steps: config.total_steps,
                    episodes: state.episodes,
                    recent_return: mean(&state.recent_returns),
                    last_eval: state.last_eval.map(|e| e.1),
                    updates_per_s: throughput.updates_per_s,
                    stats,
                });
            }

            // Checkpoint: every checkpoint_every env steps and at the end.
            let checkpoint_due = config.checkpoint_every > 0 && state.step % config.checkpoint_every == 0;
            if checkpoint_due || state.step == config.total_steps {
                state.wall_s = now_wall;
                files.save_checkpoint(&mut state, &learner, &buffer, &env, reward)?;
            }
        }
        Ok(())
    })?;

    state.wall_s = wall_before + started.elapsed().as_secs_f64();
    let finished = state.step >= config.total_steps;
    if finished {
        let mut last = learner.actor.clone();
        annotate(&mut last, &state, config, None);
        last.save(&out.join("policy"))?;
    }
    let summary = SacSummary {
        task: task.gym_id().into(),
        reward: state.reward.clone(),
        env_steps: state.step,
        episodes: state.episodes,
        last_eval: state.last_eval,
        best_eval: state.best_eval,
        wall_s: state.wall_s,
        updates_per_s: throughput.updates_per_s,
        finished,
    };
    if finished {
        store::write_json(&out.join("summary.json"), &summary)?;
    }
    Ok(summary)
}

/// The first number in a JSON object of statistics that is not finite (`null` counts: JSON has
/// no NaN, and serde_json writes one as `null`).
fn non_finite_field(stats: &serde_json::Value) -> Option<String> {
    stats.as_object()?.iter().find(|(_, v)| v.as_f64().is_none_or(|x| !x.is_finite())).map(|(k, _)| k.clone())
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Facts of the run written into a saved policy's card.
fn annotate(policy: &mut Policy, state: &LoopState, config: &SacConfig, eval: Option<&ReturnSummary>) {
    let t = &mut policy.card.training;
    t.insert("algorithm".into(), "SAC".into());
    t.insert("task".into(), state.task.gym_id().into());
    t.insert("reward".into(), state.reward.clone().into());
    t.insert("env_steps".into(), state.step.into());
    t.insert("seed".into(), config.seed.into());
    t.insert("wall_s".into(), serde_json::json!(state.wall_s));
    if let Some(e) = eval {
        t.insert("eval_mean_return".into(), serde_json::json!(e.mean_return));
        t.insert("eval_std_return".into(), serde_json::json!(e.std_return));
        t.insert("eval_episodes".into(), e.episodes.into());
    }
}

/// Takes a checkpoint of a run of `task` into the learner, the replay buffer, the env and an
/// online reward, refusing one of another run; returns the loop's state.
fn restore(
    saved: store::Saved<LearnerState, LoopState>,
    task: Task,
    learner: &mut SacLearner,
    buffer: &mut ReplayBuffer,
    env: &mut LocomotionEnv,
    reward: &mut dyn RewardSource,
) -> Result<LoopState, SacError> {
    let store::Saved { dir, tensors, learner: learned, state } = saved;
    let refuse = |why: String| SacError::Resume { dir: dir.clone(), why };
    if state.task != task {
        return Err(refuse(format!("it is a run of {}, not {}", state.task.gym_id(), task.gym_id())));
    }
    let obs_dim = env.spec().observation_space.dim();
    if state.obs.len() != obs_dim || state.obs.iter().any(|x| !x.is_finite()) {
        return Err(refuse(format!(
            "its state.json field `obs` holds {} values (finite: {}), but {} observes {obs_dim}; the checkpoint \
             is damaged: delete the run's checkpoints/ to start again",
            state.obs.len(),
            state.obs.iter().all(|x| x.is_finite()),
            task.gym_id()
        )));
    }
    learner.restore(&tensors, learned).map_err(|e| refuse(e.to_string()))?;
    // The buffer's states are as wide as the fresh one's (the absorbing indicator included), and it
    // holds as many transitions as the run's configuration says.
    let (stored_dim, act_dim) = (buffer.obs_dim(), env.spec().action_space.dim());
    if state.buffer.capacity != buffer.capacity() {
        return Err(refuse(format!(
            "its replay buffer holds {} transitions, the run's buffer_size is {}; the checkpoint is damaged: \
             delete the run's checkpoints/ to start again",
            state.buffer.capacity,
            buffer.capacity()
        )));
    }
    *buffer =
        ReplayBuffer::from_tensors(stored_dim, act_dim, &tensors, state.buffer).map_err(|e| refuse(e.to_string()))?;
    env.restore(&state.env)?;
    match (&state.reward_state, reward.checkpoint().is_some()) {
        (Some(saved), true) => reward.restore(&strip_prefix("reward", &tensors), saved).map_err(&refuse)?,
        (None, false) => {}
        (Some(_), false) => return Err(refuse("it was trained on an online reward; pass the same one".into())),
        (None, true) => return Err(refuse("it holds no online reward state; it was trained on a fixed reward".into())),
    }
    Ok(state)
}
