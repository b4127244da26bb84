//! IQ-Learn (Garg et al., NeurIPS 2021), offline: inverse soft-Q learning on the demonstrations
//! alone, for continuous actions with an actor. Derived from the paper.
//!
//! A soft Q-function determines its reward through the inverse soft Bellman operator,
//! r(s, a, s') = Q(s, a) − γ V^π(s') with V^π(s) = E_{a~π}[Q(s, a) − α log π(a|s)], so the
//! inverse RL problem becomes one over Q. With the χ² divergence as the regulariser ψ, the
//! objective the critic maximises is
//! ```text
//! J(Q) = E_{D_E}[ r − λ r² ]  −  (1 − γ) E_{ρ₀}[ V^π(s₀) ],        r = Q(s, a) − γ (1 − d) V^π(s')
//! ```
//! and offline (no data but D_E) the initial-state term is replaced by its telescoped form on
//! the demonstrations' own transitions, (1 − γ) E_{ρ₀}[V(s₀)] = E_{D_E}[V^π(s) − γ (1 − d) V^π(s')].
//! The γV(s') of both terms then cancel, leaving the critic's loss
//! ```text
//! L(Q) = mean over D_E of [ V^π(s) − Q(s, a) ]  +  λ · mean [ (Q(s, a) − γ (1 − d) V^π(s'))² ]
//! V^π(s) ≈ Q(s, ã) − α log π(ã|s),  ã ~ π(·|s)     (one sample per state, as SAC does)
//! ```
//! (λ = 1/(4·0.5) = 0.5 is the paper's χ² weight.) The actor is SAC's on the learnt Q with a
//! fixed entropy weight α: L(π) = mean over the batch's states of [α log π(ã|s) − Q(s, ã)],
//! through the critic just updated. One critic, no target network: the gradient is that of the
//! objective above, V^π's dependence on Q included.
//!
//! Outputs: the actor as a policy folder (`policy/`, what `bicql eval` reads: IQ-Learn's own
//! offline policy), and the implicit reward r = Q(s, a) − γ V^π(s') as a reward folder
//! (`reward/`, [`crate::reward::RewardForm::SoftQ`], V^π(s') from a fixed set of action samples,
//! so each transition has one reward), which SAC, the audit and `bicql run` use like any other.
//! The reward format is a function of (s, a, s') alone, with no terminal flag, so the exported
//! reward subtracts γ V^π(s') at a terminal transition too, where the learner's loss has (1 − d).
//! Demonstrations of an expert rarely end that way, but a short one can (Hopper falls).
//! The true return of the policy is measured every `eval_every` steps; checkpoints hold both
//! networks, both Adam states and the random stream, so a killed run resumes to the same files.

use crate::dataset::Dataset;
use crate::eval::{evaluate_summary, EVAL_SEED_BASE};
use crate::nn::{
    strip_prefix, threads::keep_workers_awake, with_prefix, Activation, Adam, AdamConfig, GradMode, Init, InputGrad,
    Mlp, MlpGrads, MlpTape, NamedTensor, NnError, PolicySample,
};
use crate::policy::Policy;
use crate::reward::{RewardModel, RewardNets, SoftQReward};
use crate::store::{self, CheckpointKind, OpenError, RunFolder, Start, StoreError};
use crate::valuedice::action_mse;
use bicql_envs::{EnvError, Task};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Every hyperparameter of offline IQ-Learn. In JSON any field may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IqLearnConfig {
    /// Gradient steps (each moves the critic, then the actor, once).
    pub steps: usize,
    /// Demonstration transitions per step.
    pub batch_size: usize,
    /// Discount γ.
    pub gamma: f64,
    /// The entropy weight α of V^π and of the actor's loss (fixed).
    pub alpha: f64,
    /// λ, the weight of the χ² regulariser's r².
    pub chi2_weight: f64,
    /// Adam learning rate of the critic.
    pub critic_lr: f64,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Hidden widths of the critic and the actor.
    pub hidden: Vec<usize>,
    /// M, the fixed action samples of V^π(s') in the exported reward.
    pub reward_samples: usize,
    /// Measure the policy's true return every this many steps (and at the end); 0: only at the end.
    pub eval_every: usize,
    /// Deterministic episodes per measurement.
    pub eval_episodes: usize,
    /// Write a checkpoint every this many steps (0: none).
    pub checkpoint_every: usize,
    /// Seed of the initial weights, the batch and action sampling and the reward's noise.
    pub seed: u64,
}

impl Default for IqLearnConfig {
    fn default() -> Self {
        IqLearnConfig {
            steps: 100_000,
            batch_size: 256,
            gamma: 0.99,
            alpha: 0.01,
            chi2_weight: 0.5,
            critic_lr: 3e-4,
            actor_lr: 3e-5,
            hidden: vec![256, 256],
            reward_samples: 10,
            eval_every: 10_000,
            eval_episodes: 10,
            checkpoint_every: 10_000,
            seed: 0,
        }
    }
}

impl IqLearnConfig {
    /// Offline IQ-Learn at a compute budget: 2k steps (quick), 100k (default), 300k (full).
    pub fn for_budget(budget: crate::budget::Budget) -> IqLearnConfig {
        use crate::budget::Budget;
        match budget {
            Budget::Quick => IqLearnConfig { steps: 2_000, eval_every: 0, ..IqLearnConfig::default() },
            Budget::Default => IqLearnConfig::default(),
            Budget::Full => IqLearnConfig { steps: 300_000, ..IqLearnConfig::default() },
        }
    }

    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), IqLearnError> {
        let bad = |field: &str, why: String| Err(IqLearnError::Config(format!("{field} {why}")));
        if self.steps == 0 || self.batch_size == 0 || self.eval_episodes == 0 || self.reward_samples == 0 {
            return bad("steps, batch_size, eval_episodes and reward_samples", "must be at least 1".into());
        }
        if self.reward_samples > crate::reward::MAX_SOFT_VALUE_SAMPLES {
            return bad(
                "reward_samples",
                format!(
                    "is {}; at most {} (a column of every reward evaluation each)",
                    self.reward_samples,
                    crate::reward::MAX_SOFT_VALUE_SAMPLES
                ),
            );
        }
        if let Some(why) = crate::nn::hidden_problem(&self.hidden) {
            return bad("hidden", why);
        }
        if let Some(why) = crate::nn::batch_problem(self.batch_size) {
            return bad("batch_size", why);
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return bad("gamma", format!("is {}; it must lie in (0, 1)", self.gamma));
        }
        for (field, v) in [("alpha", self.alpha), ("chi2_weight", self.chi2_weight)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("is {v}; it must be a non-negative number"));
            }
        }
        for (field, lr) in [("critic_lr", self.critic_lr), ("actor_lr", self.actor_lr)] {
            if !(lr.is_finite() && lr > 0.0) {
                return bad(field, format!("is {lr}; it must be a positive number"));
            }
        }
        Ok(())
    }
}

/// Why IQ-Learn stopped.
#[derive(Debug, Error)]
pub enum IqLearnError {
    /// A value of the [`IqLearnConfig`] is out of range (the message names the field).
    #[error("invalid IQ-Learn configuration: {0}")]
    Config(String),
    /// The dataset does not fit the task or holds no transitions.
    #[error("{0}")]
    Data(String),
    /// The networks could not be built, or an optimiser's state does not fit them.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// The simulator failed while the true return was measured.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The output folder is locked by another process, or a file of it could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The critic's loss of a batch is not finite.
    #[error("IQ-Learn diverged at step {step}: the critic's loss is not finite")]
    Diverged {
        /// The gradient step (from 1) whose loss was not finite.
        step: usize,
    },
    /// A start was refused, or the checkpoint's tensors do not fit the networks.
    #[error("cannot resume from {dir}: {why}")]
    Resume {
        /// The output folder, or the checkpoint's folder.
        dir: PathBuf,
        /// Why.
        why: String,
    },
}

impl From<OpenError> for IqLearnError {
    fn from(e: OpenError) -> Self {
        match e {
            OpenError::Store(e) => IqLearnError::Store(e),
            OpenError::Refused { dir, why } => IqLearnError::Resume { dir, why },
        }
    }
}

/// The critic's loss of one batch and its gradient with respect to every Q value.
#[derive(Debug, Clone, PartialEq)]
pub struct CriticLoss {
    /// L(Q).
    pub loss: f64,
    /// mean r = Q(s, a) − γ (1 − d) V^π(s') over the batch (the implicit reward).
    pub mean_reward: f64,
    /// dL/dQ for each of the `3n` values given to [`critic_loss`], in the same order.
    pub d_q: Vec<f32>,
}

/// L(Q) from the batch's Q values, laid out `[Q(s_j, a_j) | Q(s_j, ã_j) | Q(s'_j, ã'_j)]` (3n),
/// the log-probabilities `[log π(ã_j|s_j) | log π(ã'_j|s'_j)]` (2n) and `alive_j = 1 − d_j`.
pub fn critic_loss(q: &[f32], log_pi: &[f32], alive: &[f32], gamma: f64, alpha: f64, chi2_weight: f64) -> CriticLoss {
    let n = alive.len();
    assert!(q.len() == 3 * n && log_pi.len() == 2 * n, "critic_loss: 3n Q values and 2n log-probabilities");
    let inv_n = 1.0 / n as f64;
    let (mut loss, mut mean_reward) = (0.0f64, 0.0f64);
    let mut d_q = vec![0.0f32; 3 * n];
    for j in 0..n {
        let v = q[n + j] as f64 - alpha * log_pi[j] as f64;
        let v_next = q[2 * n + j] as f64 - alpha * log_pi[n + j] as f64;
        let discount = gamma * alive[j] as f64;
        let r = q[j] as f64 - discount * v_next;
        loss += (v - q[j] as f64 + chi2_weight * r * r) * inv_n;
        mean_reward += r * inv_n;
        d_q[j] = ((-1.0 + 2.0 * chi2_weight * r) * inv_n) as f32;
        d_q[n + j] = inv_n as f32;
        d_q[2 * n + j] = (-2.0 * chi2_weight * r * discount * inv_n) as f32;
    }
    CriticLoss { loss, mean_reward, d_q }
}

/// The critic, the actor and their optimisers.
struct Learner {
    policy: Policy,
    critic: Mlp,
    state: LearnerState,
    policy_grads: MlpGrads,
    critic_grads: MlpGrads,
    policy_tape: MlpTape,
    critic_tape: MlpTape,
    sample: PolicySample,
    config: IqLearnConfig,
}

/// Both optimisers' moments, the learner's part of a checkpoint.
#[derive(Clone, Serialize, Deserialize)]
struct LearnerState {
    policy_adam: Adam,
    critic_adam: Adam,
}

/// What one step measured.
struct StepStats {
    critic_loss: f64,
    mean_reward: f64,
    actor_loss: f64,
}

impl Learner {
    /// Fresh networks for `task` from `rng` (the actor first, then the critic).
    fn new(task: Task, config: &IqLearnConfig, rng: &mut ChaCha8Rng) -> Result<Learner, NnError> {
        let (o, d) = (task.observation_dim(), task.action_dim());
        let policy = Policy::new(task.name(), o, d, &config.hidden, rng)?;
        let sizes: Vec<usize> = std::iter::once(o + d).chain(config.hidden.iter().copied()).chain([1]).collect();
        let critic = Mlp::new(&sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, rng)?;
        Ok(Learner {
            policy_grads: policy.net.zero_grads(),
            critic_grads: critic.zero_grads(),
            policy,
            critic,
            state: LearnerState {
                policy_adam: Adam::new(AdamConfig { lr: config.actor_lr, ..AdamConfig::default() }),
                critic_adam: Adam::new(AdamConfig { lr: config.critic_lr, ..AdamConfig::default() }),
            },
            policy_tape: MlpTape::default(),
            critic_tape: MlpTape::default(),
            sample: PolicySample::default(),
            config: config.clone(),
        })
    }

    fn named_tensors(&self) -> Vec<NamedTensor> {
        let mut out = with_prefix("policy", self.policy.net.named_tensors());
        out.extend(with_prefix("critic", self.critic.named_tensors()));
        out
    }

    fn restore(&mut self, tensors: &[NamedTensor], state: LearnerState) -> Result<(), NnError> {
        self.policy.net.load_named_tensors(&strip_prefix("policy", tensors))?;
        self.critic.load_named_tensors(&strip_prefix("critic", tensors))?;
        self.state = state;
        Ok(())
    }

    /// One critic step, then one actor step, on the batch `rows` of `data`. The pool's other
    /// workers wait for the GEMMs' splits awake, as in SAC's update ([`keep_workers_awake`]): a
    /// parked worker takes about one layer's time to wake. Which thread runs a job never changes
    /// what it computes.
    fn step(&mut self, data: &Dataset, rows: &[usize], rng: &mut ChaCha8Rng) -> Result<StepStats, NnError> {
        keep_workers_awake(|| self.step_awake(data, rows, rng))
    }

    fn step_awake(&mut self, data: &Dataset, rows: &[usize], rng: &mut ChaCha8Rng) -> Result<StepStats, NnError> {
        let n = rows.len();
        let (o, d) = (data.obs_dim, data.act_dim);
        let (gamma, alpha) = (self.config.gamma, self.config.alpha);
        // π on [s | s'] in one pass: ã in the first n columns, ã' in the rest.
        let states = self.policy.net.input_mut(&mut self.policy_tape, 2 * n);
        for (j, &i) in rows.iter().enumerate() {
            states.column_mut(j).copy_from_slice(data.obs(i));
            states.column_mut(n + j).copy_from_slice(data.next_obs(i));
        }
        let head = self.policy.net.forward_tape(&mut self.policy_tape);
        self.policy.head.sample(head, rng, &mut self.sample);

        // Q on [(s, a_E) | (s, ã) | (s', ã')] in one pass.
        let x = self.critic.input_mut(&mut self.critic_tape, 3 * n);
        for (j, &i) in rows.iter().enumerate() {
            let (s, a, s2) = (data.obs(i), data.action(i), data.next_obs(i));
            let mut col = x.column_mut(j);
            col.rows_mut(0, o).copy_from_slice(s);
            col.rows_mut(o, d).copy_from_slice(a);
            let mut col = x.column_mut(n + j);
            col.rows_mut(0, o).copy_from_slice(s);
            col.rows_mut(o, d).copy_from(&self.sample.action.column(j));
            let mut col = x.column_mut(2 * n + j);
            col.rows_mut(0, o).copy_from_slice(s2);
            col.rows_mut(o, d).copy_from(&self.sample.action.column(n + j));
        }
        let q = self.critic.forward_tape(&mut self.critic_tape);
        let alive: Vec<f32> = rows.iter().map(|&i| if data.terminals[i] { 0.0 } else { 1.0 }).collect();
        let c =
            critic_loss(q.as_slice(), self.sample.log_prob.as_slice(), &alive, gamma, alpha, self.config.chi2_weight);
        if !c.loss.is_finite() {
            return Ok(StepStats { critic_loss: c.loss, mean_reward: c.mean_reward, actor_loss: f64::NAN });
        }
        self.critic.output_grad_mut(&mut self.critic_tape).copy_from_slice(&c.d_q);
        self.critic.backward_tape(&mut self.critic_tape, &mut self.critic_grads, GradMode::Overwrite, InputGrad::Skip);
        self.state.critic_adam.step_mlp(&mut self.critic, &self.critic_grads)?;

        // The actor on the updated critic: L(π) = mean [α log π(ã|s) − Q(s, ã)] over the batch's s.
        let x = self.critic.input_mut(&mut self.critic_tape, n);
        for (j, &i) in rows.iter().enumerate() {
            let mut col = x.column_mut(j);
            col.rows_mut(0, o).copy_from_slice(data.obs(i));
            col.rows_mut(o, d).copy_from(&self.sample.action.column(j));
        }
        let q_pi = self.critic.forward_tape(&mut self.critic_tape);
        let inv_n = 1.0 / n as f32;
        let actor_loss =
            (0..n).map(|j| (alpha as f32 * self.sample.log_prob[j] - q_pi[j]) as f64).sum::<f64>() * inv_n as f64;
        self.critic.output_grad_mut(&mut self.critic_tape).fill(-inv_n);
        self.critic.backward_tape(&mut self.critic_tape, &mut self.critic_grads, GradMode::Skip, InputGrad::Compute);
        let dx = self.critic_tape.input_grad().expect("input gradient was requested");
        let mut d_action = DMatrix::<f32>::zeros(d, 2 * n);
        d_action.columns_mut(0, n).copy_from(&dx.rows(o, d));
        let d_log_prob = DMatrix::from_fn(1, 2 * n, |_, j| if j < n { alpha as f32 * inv_n } else { 0.0 });
        let mut d_head = DMatrix::zeros(0, 0);
        self.policy.head.backward(&self.sample, &d_action, &d_log_prob, &mut d_head);
        self.policy.net.backward(
            &mut self.policy_tape,
            &d_head,
            &mut self.policy_grads,
            GradMode::Overwrite,
            InputGrad::Skip,
        );
        self.state.policy_adam.step_mlp(&mut self.policy.net, &self.policy_grads)?;
        Ok(StepStats { critic_loss: c.loss, mean_reward: c.mean_reward, actor_loss })
    }
}

/// Offline IQ-Learn's training step (critic, then actor) on random data of `task`'s sizes, for
/// `bicql bench peers`: `steps` steps per window, best of `windows` windows, on the current rayon
/// pool. Returns (steps per second, GEMM flops of one step).
pub fn bench_steps(task: Task, config: &IqLearnConfig, steps: usize, windows: usize) -> (f64, f64) {
    let (o, d) = (task.observation_dim(), task.action_dim());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let data = crate::dataset::random_transitions(o, d, 4096, &mut rng);
    let mut learner = Learner::new(task, config, &mut rng).expect("benchmark sizes are valid");
    let n = config.batch_size;
    let mut run = |k: usize, rng: &mut ChaCha8Rng| {
        for _ in 0..k {
            let rows: Vec<usize> = (0..n).map(|_| rng.gen_range(0..data.len())).collect();
            learner.step(&data, &rows, rng).expect("benchmark step");
        }
    };
    run(steps.min(10), &mut rng);
    let best = (0..windows)
        .map(|_| {
            let t = std::time::Instant::now();
            run(steps, &mut rng);
            steps as f64 / t.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max);
    let (actor, critic) = (&learner.policy.net, &learner.critic);
    let flops = actor.forward_flops(2 * n)
        + actor.backward_flops(2 * n, InputGrad::Skip)
        + critic.forward_flops(3 * n)
        + critic.backward_flops(3 * n, InputGrad::Skip)
        + critic.forward_flops(n)
        + critic.input_grad_flops(n);
    (best, flops)
}

/// One row of `evals.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IqLearnEval {
    /// Gradient steps taken when the return was measured.
    pub step: usize,
    /// L(Q) of the last batch.
    pub critic_loss: f64,
    /// The mean implicit reward of the last batch.
    pub mean_reward: f64,
    /// L(π) of the last batch.
    pub actor_loss: f64,
    /// Mean over D_E of ‖a_π(s) − a_E‖² with the deterministic policy (a diagnostic).
    pub action_mse: f64,
    /// Mean true (undiscounted) return of the deterministic episodes.
    pub mean_return: f64,
    /// Population standard deviation (÷ n) of those returns.
    pub std_return: f64,
    /// Mean episode length, in steps.
    pub mean_length: f64,
}

/// What a finished run reports (also `summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IqLearnSummary {
    /// The task's Gymnasium id, e.g. `Hopper-v4`.
    pub task: String,
    /// Demonstration transitions the networks were trained on.
    pub expert_transitions: usize,
    /// Every measurement, in step order, those before a resume included.
    pub evals: Vec<IqLearnEval>,
    /// The policy's folder (`out/policy`), loadable with [`Policy::load`]; written only when the
    /// run reached `steps`.
    pub policy_dir: PathBuf,
    /// The implicit reward's folder (`out/reward`), loadable with [`RewardModel::load`]; likewise.
    pub reward_dir: PathBuf,
}

/// How [`train`] is to run.
#[derive(Debug, Clone, Default)]
pub struct IqLearnOptions {
    /// Continue from the latest checkpoint in the output folder.
    pub resume: bool,
    /// Stop (as if killed) after this step, having written whatever falls due at it.
    pub stop_at: Option<usize>,
}

/// IQ-Learn's checkpoints (a resume may change only the number of steps).
const CHECKPOINT: CheckpointKind<IqLearnConfig> =
    CheckpointKind { learner: "IQ-Learn", format: 1, may_change: "steps", adopt: |saved, now| saved.steps = now.steps };

#[derive(Serialize, Deserialize)]
struct LoopState {
    step: usize,
    rng: ChaCha8Rng,
    evals: Vec<IqLearnEval>,
}

fn evals_csv(evals: &[IqLearnEval]) -> String {
    let mut csv =
        String::from("step,critic_loss,mean_reward,actor_loss,action_mse,mean_return,std_return,mean_length\n");
    for e in evals {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            e.step,
            e.critic_loss,
            e.mean_reward,
            e.actor_loss,
            e.action_mse,
            e.mean_return,
            e.std_return,
            e.mean_length
        ));
    }
    csv
}

/// Trains offline IQ-Learn on the expert transitions of `data` (all of it when none are marked)
/// for `task`, writing `config.json`, `evals.csv`, `checkpoints/`, `policy/`, `reward/` and
/// `summary.json` into `out`.
///
/// ```no_run
/// use bicql_core::{dataset::Dataset, iqlearn};
/// let data = Dataset::read_hdf5(std::path::Path::new("demos.hdf5"))?;
/// let summary = iqlearn::train(&data, bicql_envs::Task::Hopper, &iqlearn::IqLearnConfig::default(),
///                              std::path::Path::new("out/iqlearn"), &Default::default(), &mut |_| {})?;
/// println!("policy's final true return {:.1}", summary.evals.last().unwrap().mean_return);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn train(
    data: &Dataset,
    task: Task,
    config: &IqLearnConfig,
    out: &Path,
    options: &IqLearnOptions,
    progress: &mut dyn FnMut(&IqLearnEval),
) -> Result<IqLearnSummary, IqLearnError> {
    config.validate()?;
    let rows = data.demonstrations_for(task).map_err(IqLearnError::Data)?;
    let description = serde_json::json!({ "algorithm": "IQ-Learn (offline)", "task": task.gym_id(), "config": config });
    let (folder, start): (_, Start<LearnerState, LoopState>) =
        RunFolder::open(out, options.resume, CHECKPOINT, config, &description)?;

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut learner = Learner::new(task, config, &mut rng)?;
    let mut state = match start {
        Start::Resume(saved) => {
            let refuse = |e: NnError| IqLearnError::Resume { dir: saved.dir.clone(), why: e.to_string() };
            learner.restore(&saved.tensors, saved.learner).map_err(refuse)?;
            store::write_atomic(&out.join("evals.csv"), evals_csv(&saved.state.evals).as_bytes())?;
            saved.state
        }
        Start::Fresh => LoopState { step: 0, rng, evals: Vec::new() },
    };

    let mut batch = vec![0usize; config.batch_size];
    let stop = options.stop_at.unwrap_or(config.steps).min(config.steps);
    while state.step < stop {
        state.step += 1;
        let step = state.step;
        let rng = &mut state.rng;
        batch.iter_mut().for_each(|b| *b = rows[rng.gen_range(0..rows.len())]);
        let stats = learner.step(data, &batch, rng)?;
        if !stats.critic_loss.is_finite() {
            return Err(IqLearnError::Diverged { step });
        }
        if step == config.steps || (config.eval_every > 0 && step % config.eval_every == 0) {
            let s = evaluate_summary(&learner.policy, task, config.eval_episodes, EVAL_SEED_BASE)?;
            let e = IqLearnEval {
                step,
                critic_loss: stats.critic_loss,
                mean_reward: stats.mean_reward,
                actor_loss: stats.actor_loss,
                action_mse: action_mse(&learner.policy, data, &rows),
                mean_return: s.mean_return,
                std_return: s.std_return,
                mean_length: s.mean_length,
            };
            state.evals.push(e.clone());
            store::write_atomic(&out.join("evals.csv"), evals_csv(&state.evals).as_bytes())?;
            progress(&e);
        }
        if step == stop || (config.checkpoint_every > 0 && step % config.checkpoint_every == 0) {
            folder.save(step as u64, &learner.named_tensors(), &learner.state, &state)?;
        }
    }
    let (policy_dir, reward_dir) = (out.join("policy"), out.join("reward"));
    let summary = IqLearnSummary {
        task: task.gym_id().into(),
        expert_transitions: rows.len(),
        evals: state.evals,
        policy_dir,
        reward_dir,
    };
    if stop < config.steps {
        return Ok(summary);
    }
    let mut policy = learner.policy;
    let t = &mut policy.card.training;
    t.insert("algorithm".into(), serde_json::json!("IQ-Learn (offline)"));
    t.insert("gradient_steps".into(), serde_json::json!(stop));
    t.insert("expert_transitions".into(), serde_json::json!(rows.len()));
    t.insert("seed".into(), serde_json::json!(config.seed));
    policy.save(&summary.policy_dir)?;
    let nets = RewardNets::SoftQ(SoftQReward::new(
        learner.critic,
        policy.net.clone(),
        policy.head,
        config.gamma,
        config.alpha,
        config.reward_samples,
        config.seed,
    ));
    let provenance = serde_json::json!({ "algorithm": "IQ-Learn (offline)", "config": config });
    RewardModel::fitted_nets(nets, Some(task.name()), provenance, data).save(&summary.reward_dir)?;
    store::write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};

    /// dL/dθ of the critic through a small MLP, against central differences of L.
    #[test]
    fn the_critic_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (o, d, n) = (3usize, 2usize, 6usize);
        let critic =
            Mlp::new(&[o + d, 8, 1], Activation::Tanh, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
        let x = DMatrix::from_fn(o + d, 3 * n, |_, _| rng.gen_range(-1.0f32..1.0));
        let log_pi: Vec<f32> = (0..2 * n).map(|_| rng.gen_range(-3.0f32..1.0)).collect();
        let alive: Vec<f32> = (0..n).map(|j| if j == 2 { 0.0 } else { 1.0 }).collect();
        let loss_of = |net: &Mlp| {
            let q = net.forward(&x, &mut MlpTape::default()).clone();
            critic_loss(q.as_slice(), &log_pi, &alive, 0.9, 0.3, 0.5)
        };
        let c = loss_of(&critic);
        let mut tape = MlpTape::default();
        critic.forward(&x, &mut tape);
        let mut grads = critic.zero_grads();
        critic.backward(
            &mut tape,
            &DMatrix::from_row_slice(1, 3 * n, &c.d_q),
            &mut grads,
            GradMode::Overwrite,
            InputGrad::Skip,
        );
        let analytic: Vec<f32> = grads.tensors().flat_map(|t| t.to_vec()).collect();
        let mut work = critic.clone();
        let (h, mut k, mut worst) = (1e-2f32, 0usize, 0.0f64);
        let sizes: Vec<usize> = work.params().map(|p| p.len()).collect();
        for (t, &len) in sizes.iter().enumerate() {
            for e in 0..len {
                let w0 = work.params_mut().nth(t).unwrap()[e];
                work.params_mut().nth(t).unwrap()[e] = w0 + h;
                let up = loss_of(&work).loss;
                work.params_mut().nth(t).unwrap()[e] = w0 - h;
                let down = loss_of(&work).loss;
                work.params_mut().nth(t).unwrap()[e] = w0;
                let numeric = (up - down) / (2.0 * h as f64);
                worst = worst.max((numeric - analytic[k] as f64).abs() / (1e-2 + numeric.abs()));
                k += 1;
            }
        }
        assert!(worst < 2e-2, "largest relative gradient error {worst}");
    }

    /// A one-state bandit that ends after one step, a ~ N(m, s²) demonstrated, Q(a) = c − k(a − m)²/2
    /// and π its soft-optimal policy N(m, α/k). The χ²-regularised objective has its optimum at
    /// c = k s²/2, k = (√(1 + 8λα) − 1) / (4λ s²) (closed form); the loss's minimiser over (c, k)
    /// must be there, and not at the unregularised k = α/s² (π = the expert).
    #[test]
    fn a_gaussian_bandit_has_the_closed_form_optimum() {
        let (m, s, alpha, lambda) = (0.3f64, 0.5f64, 1.0f64, 0.5f64);
        let k_star = ((1.0 + 8.0 * lambda * alpha).sqrt() - 1.0) / (4.0 * lambda * s * s);
        let c_star = k_star * s * s / 2.0;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 20_000;
        let expert: Vec<f64> = (0..n).map(|_| m + s * Distribution::<f64>::sample(&StandardNormal, &mut rng)).collect();
        let eps: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
        let alive = vec![0.0f32; n];
        let loss = |c: f64, k: f64| {
            let q = |a: f64| c - k * (a - m).powi(2) / 2.0;
            let std = (alpha / k).sqrt();
            let mut values = vec![0.0f32; 3 * n];
            let mut log_pi = vec![0.0f32; 2 * n];
            for j in 0..n {
                let a = m + std * eps[j];
                values[j] = q(expert[j]) as f32;
                values[n + j] = q(a) as f32;
                log_pi[j] = (-0.5 * eps[j] * eps[j] - std.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()) as f32;
            }
            critic_loss(&values, &log_pi, &alive, 0.99, alpha, lambda).loss
        };
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for a in 0..=60 {
            for b in 0..=60 {
                let (c, k) = (c_star * (0.4 + a as f64 * 0.02), k_star * (0.4 + b as f64 * 0.02));
                let l = loss(c, k);
                if l < best.0 {
                    best = (l, c, k);
                }
            }
        }
        let (_, c, k) = best;
        assert!((k / k_star - 1.0).abs() < 0.05, "k = {k}, closed form {k_star}");
        assert!((c / c_star - 1.0).abs() < 0.1, "c = {c}, closed form {c_star}");
        assert!((k - alpha / (s * s)).abs() > 0.2 * k_star, "the regulariser must move the optimum");
    }

    #[test]
    fn bad_configurations_name_the_field() {
        let err = IqLearnConfig { gamma: 1.0, ..Default::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("gamma"), "{err}");
        let err = IqLearnConfig { chi2_weight: -1.0, ..Default::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("chi2_weight"), "{err}");
    }
}
