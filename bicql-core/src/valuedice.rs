//! ValueDICE (Kostrikov, Nachum & Tompson 2020), offline: the paper's strongest baseline. A policy
//! and a "value" ν(s, a) play a saddle-point game whose value is −KL(d^π ‖ d^E), estimated from the
//! demonstrations alone (no reward, no simulator while learning):
//! ```text
//! J(ν, π) = log E_{(s,a,s') ~ D_E} exp( ν(s, a) − γ (1 − d) ν(s', a') )  −  (1 − γ) E_{s ~ D_E} ν(s, a₀)
//!           a' ~ π(·|s'),  a₀ ~ π(·|s)   (the demonstrations' states stand in for the initial states)
//! ν ← descend J,      π ← ascend J − λ_orth · R_orth(π)
//! ```
//! Both players step on the same batch from the same J (simultaneous gradients). This is the
//! offline setting of Acme's implementation (`alpha = 0`, `nu_reg_scale = 0`: no replay
//! regularisation and no gradient penalty, since there is no replay data), with its defaults:
//! ν learning rate 1e-3, policy 1e-5, orthogonal regularisation 1e-4 on the policy's weight
//! matrices (Brock et al. 2018: Σ_{i≠k} (W Wᵀ)²_ik), batch 256, γ 0.99. One departure: a
//! terminal transition's next state is the absorbing end of the episode, valued 0 (the `(1 − d)`),
//! rather than Acme's discount-free bootstrap from it.
//!
//! The policy is the same tanh-squashed Gaussian MLP SAC and BC train, so `bicql eval` and the
//! other tools read it; its deterministic action is what is evaluated. The true return is
//! measured every `eval_every` steps with the protocol of the rest of bicql. Checkpoints every
//! `checkpoint_every` steps hold both networks, both Adam states and the random stream, so a
//! killed run resumes to the same files.

use crate::dataset::Dataset;
use crate::eval::{evaluate_summary, EVAL_SEED_BASE};
use crate::nn::gemm::{gemm, Op};
use crate::nn::{
    strip_prefix, with_prefix, Activation, Adam, AdamConfig, GradMode, Init, InputGrad, Mlp, MlpGrads, MlpTape,
    NamedTensor, NnError, PolicySample,
};
use crate::policy::Policy;
use crate::store::{self, CheckpointKind, OpenError, RunFolder, Start, StoreError};
use crate::tensorboard::EventLog;
use bicql_envs::{EnvError, Task};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Every hyperparameter of ValueDICE. In JSON any field may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValueDiceConfig {
    /// Gradient steps (each moves ν and π once).
    pub steps: usize,
    /// Demonstration transitions per step.
    pub batch_size: usize,
    /// Discount γ of the Bellman operator inside J.
    pub gamma: f64,
    /// Adam learning rate of ν.
    pub nu_lr: f64,
    /// Adam learning rate of the policy (small, as in the original: the game is unstable otherwise).
    pub policy_lr: f64,
    /// Weight λ_orth of the orthogonal regulariser on the policy's weight matrices.
    pub orthogonal_reg: f64,
    /// Hidden widths of ν and of the policy.
    pub hidden: Vec<usize>,
    /// Measure the true return every this many steps (and at the end); 0: only at the end.
    pub eval_every: usize,
    /// Deterministic episodes per measurement.
    pub eval_episodes: usize,
    /// Write a checkpoint every this many steps (0: none).
    pub checkpoint_every: usize,
    /// Seed of the initial weights and of the batch and policy sampling.
    pub seed: u64,
}

impl Default for ValueDiceConfig {
    fn default() -> Self {
        ValueDiceConfig {
            steps: 200_000,
            batch_size: 256,
            gamma: 0.99,
            nu_lr: 1e-3,
            policy_lr: 1e-5,
            orthogonal_reg: 1e-4,
            hidden: vec![256, 256],
            eval_every: 10_000,
            eval_episodes: 10,
            checkpoint_every: 10_000,
            seed: 0,
        }
    }
}

impl ValueDiceConfig {
    /// Offline ValueDICE at a compute budget: 2k steps (quick), 200k (default), 500k (full).
    pub fn for_budget(budget: crate::budget::Budget) -> ValueDiceConfig {
        use crate::budget::Budget;
        match budget {
            Budget::Quick => ValueDiceConfig { steps: 2_000, eval_every: 0, ..ValueDiceConfig::default() },
            Budget::Default => ValueDiceConfig::default(),
            Budget::Full => ValueDiceConfig { steps: 500_000, ..ValueDiceConfig::default() },
        }
    }
}

impl ValueDiceConfig {
    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), ValueDiceError> {
        let bad = |field: &str, why: &str| Err(ValueDiceError::Config(format!("{field} {why}")));
        if self.steps == 0 || self.batch_size == 0 || self.eval_episodes == 0 {
            return bad("steps, batch_size and eval_episodes", "must be at least 1");
        }
        if let Some(why) = crate::nn::hidden_problem(&self.hidden) {
            return bad("hidden", &why);
        }
        if let Some(why) = crate::nn::batch_problem(self.batch_size) {
            return bad("batch_size", &why);
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return bad("gamma", &format!("is {}; it must lie in (0, 1)", self.gamma));
        }
        for (field, lr) in [("nu_lr", self.nu_lr), ("policy_lr", self.policy_lr)] {
            if !(lr.is_finite() && lr > 0.0) {
                return bad(field, &format!("is {lr}; it must be a positive number"));
            }
        }
        if !(self.orthogonal_reg.is_finite() && self.orthogonal_reg >= 0.0) {
            return bad("orthogonal_reg", "must be a non-negative number");
        }
        Ok(())
    }
}

/// Why ValueDICE stopped.
#[derive(Debug, Error)]
pub enum ValueDiceError {
    /// A value of the [`ValueDiceConfig`] is out of range (the message names the field).
    #[error("invalid ValueDICE configuration: {0}")]
    Config(String),
    /// The dataset does not fit the task (other observation or action sizes) or holds no
    /// transitions.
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
    /// The objective J of a batch is not finite (NaN or infinite).
    #[error("ValueDICE diverged at step {step}: the objective is not finite")]
    Diverged {
        /// The gradient step (from 1) whose objective was not finite.
        step: usize,
    },
    /// A start was refused ([`OpenError::Refused`]: a resume without a checkpoint or of another
    /// format or configuration; a fresh start over a run is `StoreError::Occupied`), or the checkpoint's tensors do not fit
    /// the networks.
    #[error("cannot resume from {dir}: {why}")]
    Resume {
        /// The output folder, or the checkpoint's folder.
        dir: PathBuf,
        /// Why.
        why: String,
    },
}

impl From<OpenError> for ValueDiceError {
    fn from(e: OpenError) -> Self {
        match e {
            OpenError::Store(e) => ValueDiceError::Store(e),
            OpenError::Refused { dir, why } => ValueDiceError::Resume { dir, why },
        }
    }
}

/// One row of `evals.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueDiceEval {
    /// Gradient steps taken when the return was measured.
    pub step: usize,
    /// J(ν, π) on the last batch (ν descends it, π ascends it).
    pub objective: f64,
    /// Mean over D_E of ‖a_π(s) − a_E‖², the deterministic policy's squared distance from the
    /// demonstrated action (ValueDICE never minimises it directly; it is the diagnostic).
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
pub struct ValueDiceSummary {
    /// The task's Gymnasium id, e.g. `Hopper-v4`.
    pub task: String,
    /// Demonstration transitions the players were trained on.
    pub expert_transitions: usize,
    /// Every measurement of the true return, in step order, those before a resume included.
    pub evals: Vec<ValueDiceEval>,
    /// The trained policy's folder (`out/policy`), loadable with [`Policy::load`]; written only
    /// when the run reached `steps` (not when stopped at [`ValueDiceOptions::stop_at`]).
    pub policy_dir: PathBuf,
}

/// How [`train`] is to run.
#[derive(Debug, Clone, Default)]
pub struct ValueDiceOptions {
    /// Continue from the latest checkpoint in the output folder.
    pub resume: bool,
    /// Stop (as if killed) after this step, having written whatever falls due at it.
    pub stop_at: Option<usize>,
}

/// `R_orth = Σ_layers Σ_{i≠k} (W Wᵀ)²_ik` of `net`'s weight matrices; with `grads`, adds
/// `scale · dR_orth/dW = scale · 4 (P ⊙ (1 − I)) W` (P = W Wᵀ) to each layer's weight gradient.
pub fn orthogonal_regularisation(net: &Mlp, scale: f32, grads: Option<&mut MlpGrads>) -> f64 {
    let mut total = 0.0f64;
    let mut grads = grads;
    for (k, layer) in net.layers.iter().enumerate() {
        let w = &layer.weight;
        let mut p = DMatrix::<f32>::zeros(w.nrows(), w.nrows());
        gemm(1.0, w, Op::Id, w, Op::Tr, 0.0, &mut p);
        p.fill_diagonal(0.0);
        total += p.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>();
        if let Some(g) = grads.as_deref_mut() {
            gemm(4.0 * scale, &p, Op::Id, w, Op::Id, 1.0, &mut g.layers[k].weight);
        }
    }
    total
}

/// The two players and their optimisers.
struct Learner {
    policy: Policy,
    nu: Mlp,
    state: LearnerState,
    policy_grads: MlpGrads,
    nu_grads: MlpGrads,
    policy_tape: MlpTape,
    nu_tape: MlpTape,
    sample: PolicySample,
    gamma: f32,
    orthogonal_reg: f32,
    // Scratch of the policy's backward pass, reused every step.
    d_action: DMatrix<f32>,
    d_log_prob: DMatrix<f32>,
    d_head: DMatrix<f32>,
}

/// What of the learner a checkpoint holds besides its networks: both optimisers' moments.
#[derive(Clone, Serialize, Deserialize)]
struct LearnerState {
    policy_adam: Adam,
    nu_adam: Adam,
}

impl Learner {
    /// Fresh players for `task` from `rng` (the policy first, then ν).
    fn new(task: Task, config: &ValueDiceConfig, rng: &mut ChaCha8Rng) -> Result<Learner, NnError> {
        let (o, d) = (task.observation_dim(), task.action_dim());
        let policy = Policy::new(task.name(), o, d, &config.hidden, rng)?;
        let sizes: Vec<usize> = std::iter::once(o + d).chain(config.hidden.iter().copied()).chain([1]).collect();
        let nu = Mlp::new(&sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, rng)?;
        Ok(Learner {
            policy_grads: policy.net.zero_grads(),
            nu_grads: nu.zero_grads(),
            policy,
            nu,
            state: LearnerState {
                policy_adam: Adam::new(AdamConfig { lr: config.policy_lr, ..AdamConfig::default() }),
                nu_adam: Adam::new(AdamConfig { lr: config.nu_lr, ..AdamConfig::default() }),
            },
            policy_tape: MlpTape::default(),
            nu_tape: MlpTape::default(),
            sample: PolicySample::default(),
            gamma: config.gamma as f32,
            orthogonal_reg: config.orthogonal_reg as f32,
            d_action: DMatrix::zeros(0, 0),
            d_log_prob: DMatrix::zeros(0, 0),
            d_head: DMatrix::zeros(0, 0),
        })
    }

    fn named_tensors(&self) -> Vec<NamedTensor> {
        let mut out = with_prefix("policy", self.policy.net.named_tensors());
        out.extend(with_prefix("nu", self.nu.named_tensors()));
        out
    }

    /// Takes a checkpoint's networks and optimiser state.
    fn restore(&mut self, tensors: &[NamedTensor], state: LearnerState) -> Result<(), NnError> {
        self.policy.net.load_named_tensors(&strip_prefix("policy", tensors))?;
        self.nu.load_named_tensors(&strip_prefix("nu", tensors))?;
        self.state = state;
        Ok(())
    }

    /// One simultaneous step of both players on the batch `rows` of `data`; returns J.
    fn step(&mut self, data: &Dataset, rows: &[usize], rng: &mut ChaCha8Rng) -> Result<f64, NnError> {
        let n = rows.len();
        let (o, d) = (data.obs_dim, data.act_dim);
        // π on [s | s'] in one pass: a₀ ~ π(·|s) in the first n columns, a' ~ π(·|s') in the rest.
        let states = self.policy.net.input_mut(&mut self.policy_tape, 2 * n);
        for (j, &i) in rows.iter().enumerate() {
            states.column_mut(j).copy_from_slice(data.obs(i));
            states.column_mut(n + j).copy_from_slice(data.next_obs(i));
        }
        let head = self.policy.net.forward_tape(&mut self.policy_tape);
        self.policy.head.sample(head, rng, &mut self.sample);

        // ν on [(s, a_E) | (s', a') | (s, a₀)] in one pass.
        let x = self.nu.input_mut(&mut self.nu_tape, 3 * n);
        for (j, &i) in rows.iter().enumerate() {
            let (s, a, s2) = (data.obs(i), data.action(i), data.next_obs(i));
            let mut col = x.column_mut(j);
            col.rows_mut(0, o).copy_from_slice(s);
            col.rows_mut(o, d).copy_from_slice(a);
            let mut col = x.column_mut(n + j);
            col.rows_mut(0, o).copy_from_slice(s2);
            col.rows_mut(o, d).copy_from(&self.sample.action.column(n + j));
            let mut col = x.column_mut(2 * n + j);
            col.rows_mut(0, o).copy_from_slice(s);
            col.rows_mut(o, d).copy_from(&self.sample.action.column(j));
        }
        let nu = self.nu.forward_tape(&mut self.nu_tape);

        // diff_j = ν(s, a_E) − γ (1 − d) ν(s', a');  J = log mean exp(diff) − (1 − γ) mean ν(s, a₀).
        let gamma = self.gamma;
        let alive: Vec<f32> = rows.iter().map(|&i| if data.terminals[i] { 0.0 } else { 1.0 }).collect();
        let diff: Vec<f32> = (0..n).map(|j| nu[j] - gamma * alive[j] * nu[n + j]).collect();
        let max = diff.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let exp: Vec<f64> = diff.iter().map(|&v| ((v - max) as f64).exp()).collect();
        let sum: f64 = exp.iter().sum();
        let log_mean_exp = max as f64 + (sum / n as f64).ln();
        let initial = (0..n).map(|j| nu[2 * n + j] as f64).sum::<f64>() / n as f64;
        let objective = log_mean_exp - (1.0 - gamma as f64) * initial;

        // dJ/dν: the softmax weights w_j at (s, a_E), −γ (1 − d) w_j at (s', a'), −(1 − γ)/n at (s, a₀).
        let d_nu = self.nu.output_grad_mut(&mut self.nu_tape);
        for j in 0..n {
            let w = (exp[j] / sum) as f32;
            d_nu[j] = w;
            d_nu[n + j] = -gamma * alive[j] * w;
            d_nu[2 * n + j] = -(1.0 - gamma) / n as f32;
        }
        // ν descends J; the same pass gives dJ/da for the policy (which ascends J, so it descends −J).
        self.nu.backward_tape(&mut self.nu_tape, &mut self.nu_grads, GradMode::Overwrite, InputGrad::Compute);
        let dx = self.nu_tape.input_grad().expect("input gradient was requested");
        // Exactly the shapes (and zeros) a fresh allocation would give, without one per step.
        let zeroed = |m: &mut DMatrix<f32>, rows: usize, cols: usize| {
            if m.shape() != (rows, cols) {
                *m = DMatrix::zeros(rows, cols);
            }
            m.fill(0.0);
        };
        zeroed(&mut self.d_action, d, 2 * n);
        zeroed(&mut self.d_log_prob, 1, 2 * n);
        zeroed(&mut self.d_head, self.policy.head.head_dim(), 2 * n);
        for j in 0..n {
            for k in 0..d {
                self.d_action[(k, j)] = -dx[(o + k, 2 * n + j)];
                self.d_action[(k, n + j)] = -dx[(o + k, n + j)];
            }
        }
        self.policy.head.backward(&self.sample, &self.d_action, &self.d_log_prob, &mut self.d_head);
        self.policy.net.backward(
            &mut self.policy_tape,
            &self.d_head,
            &mut self.policy_grads,
            GradMode::Overwrite,
            InputGrad::Skip,
        );
        if self.orthogonal_reg > 0.0 {
            orthogonal_regularisation(&self.policy.net, self.orthogonal_reg, Some(&mut self.policy_grads));
        }
        self.state.nu_adam.step_mlp(&mut self.nu, &self.nu_grads)?;
        self.state.policy_adam.step_mlp(&mut self.policy.net, &self.policy_grads)?;
        Ok(objective)
    }
}

/// Mean over `rows` of ‖a_π(s) − a‖² with π's deterministic action.
pub fn action_mse(policy: &Policy, data: &Dataset, rows: &[usize]) -> f64 {
    let mut total = 0.0f64;
    let (mut tape, mut actions) = (MlpTape::default(), DMatrix::zeros(0, 0));
    for chunk in rows.chunks(4096) {
        let obs = DMatrix::from_fn(data.obs_dim, chunk.len(), |r, c| data.obs(chunk[c])[r]);
        policy.act_deterministic_batch(&obs, &mut tape, &mut actions);
        for (c, &i) in chunk.iter().enumerate() {
            total += (0..data.act_dim).map(|k| ((actions[(k, c)] - data.action(i)[k]) as f64).powi(2)).sum::<f64>();
        }
    }
    total / rows.len().max(1) as f64
}

/// ValueDICE's checkpoints (a resume may change only the number of steps).
const CHECKPOINT: CheckpointKind<ValueDiceConfig> = CheckpointKind {
    learner: "ValueDICE",
    format: 1,
    may_change: "steps",
    adopt: |saved, now| saved.steps = now.steps,
};

/// What of the training loop a checkpoint holds.
#[derive(Serialize, Deserialize)]
struct LoopState {
    /// Steps completed.
    step: usize,
    rng: ChaCha8Rng,
    evals: Vec<ValueDiceEval>,
}

fn evals_csv(evals: &[ValueDiceEval]) -> String {
    let mut csv = String::from("step,objective,action_mse,mean_return,std_return,mean_length\n");
    for e in evals {
        csv.push_str(&format!(
            "{},{},{},{},{},{}\n",
            e.step, e.objective, e.action_mse, e.mean_return, e.std_return, e.mean_length
        ));
    }
    csv
}

/// Trains ValueDICE on the expert transitions of `data` (all of it when none are marked) for
/// `task`, writing `config.json`, `evals.csv`, `checkpoints/`, `policy/` and `summary.json` into `out`.
///
/// ```no_run
/// use bicql_core::{dataset::Dataset, valuedice};
/// let data = Dataset::read_hdf5(std::path::Path::new("demos.hdf5"))?;
/// let summary = valuedice::train(&data, bicql_envs::Task::Hopper, &valuedice::ValueDiceConfig::default(),
///                                std::path::Path::new("out/valuedice"), &Default::default(), &mut |_| {})?;
/// println!("final true return {:.1}", summary.evals.last().unwrap().mean_return);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn train(
    data: &Dataset,
    task: Task,
    config: &ValueDiceConfig,
    out: &Path,
    options: &ValueDiceOptions,
    progress: &mut dyn FnMut(&ValueDiceEval),
) -> Result<ValueDiceSummary, ValueDiceError> {
    config.validate()?;
    let rows = data.demonstrations_for(task).map_err(ValueDiceError::Data)?;
    let description =
        serde_json::json!({ "algorithm": "ValueDICE (offline)", "task": task.gym_id(), "config": config });
    let (folder, start): (_, Start<LearnerState, LoopState>) =
        RunFolder::open(out, options.resume, CHECKPOINT, config, &description)?;

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut learner = Learner::new(task, config, &mut rng)?;
    let resumed = matches!(start, Start::Resume(_));
    let mut state = match start {
        Start::Resume(saved) => {
            let refuse = |e: NnError| ValueDiceError::Resume { dir: saved.dir.clone(), why: e.to_string() };
            learner.restore(&saved.tensors, saved.learner).map_err(refuse)?;
            let state = saved.state;
            store::write_atomic(&out.join("evals.csv"), evals_csv(&state.evals).as_bytes())?;
            state
        }
        Start::Fresh => LoopState { step: 0, rng, evals: Vec::new() },
    };
    let events = EventLog::open(out, resumed.then_some(state.step as u64)).map_err(StoreError::from)?;

    let n = config.batch_size;
    let mut batch = vec![0usize; n];
    let stop = options.stop_at.unwrap_or(config.steps).min(config.steps);
    while state.step < stop {
        state.step += 1;
        let step = state.step;
        let rng = &mut state.rng;
        batch.iter_mut().for_each(|b| *b = rows[rng.gen_range(0..rows.len())]);
        let objective = learner.step(data, &batch, rng)?;
        if !objective.is_finite() {
            return Err(ValueDiceError::Diverged { step });
        }
        let measure = step == config.steps || (config.eval_every > 0 && step % config.eval_every == 0);
        if measure {
            let s = evaluate_summary(&learner.policy, task, config.eval_episodes, EVAL_SEED_BASE)?;
            let e = ValueDiceEval {
                step,
                objective,
                action_mse: action_mse(&learner.policy, data, &rows),
                mean_return: s.mean_return,
                std_return: s.std_return,
                mean_length: s.mean_length,
            };
            state.evals.push(e.clone());
            store::write_atomic(&out.join("evals.csv"), evals_csv(&state.evals).as_bytes())?;
            let values = [
                ("valuedice/objective", e.objective),
                ("valuedice/action_mse", e.action_mse),
                ("valuedice/mean_return", e.mean_return),
                ("valuedice/std_return", e.std_return),
                ("valuedice/mean_length", e.mean_length),
            ];
            events.scalars(step as u64, &values).map_err(StoreError::from)?;
            progress(&e);
        }
        if step == stop || (config.checkpoint_every > 0 && step % config.checkpoint_every == 0) {
            folder.save(step as u64, &learner.named_tensors(), &learner.state, &state)?;
        }
    }
    let (mut policy, evals) = (learner.policy, state.evals);
    let t = &mut policy.card.training;
    t.insert("algorithm".into(), serde_json::json!("ValueDICE (offline)"));
    t.insert("gradient_steps".into(), serde_json::json!(stop));
    t.insert("expert_transitions".into(), serde_json::json!(rows.len()));
    t.insert("seed".into(), serde_json::json!(config.seed));
    let policy_dir = out.join("policy");
    if stop == config.steps {
        policy.save(&policy_dir)?;
        let summary =
            ValueDiceSummary { task: task.gym_id().into(), expert_transitions: rows.len(), evals, policy_dir };
        store::write_json(&out.join("summary.json"), &summary)?;
        return Ok(summary);
    }
    Ok(ValueDiceSummary { task: task.gym_id().into(), expert_transitions: rows.len(), evals, policy_dir })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthogonal_regularisation_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut net =
            Mlp::new(&[4, 6, 3], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
        let mut grads = net.zero_grads();
        let value = orthogonal_regularisation(&net, 1.0, Some(&mut grads));
        assert!(value > 0.0);
        let eps = 1e-3f32;
        for layer in 0..2 {
            for idx in [0, 5, 11] {
                let w0 = net.layers[layer].weight.as_slice()[idx];
                net.layers[layer].weight.as_mut_slice()[idx] = w0 + eps;
                let up = orthogonal_regularisation(&net, 1.0, None);
                net.layers[layer].weight.as_mut_slice()[idx] = w0 - eps;
                let down = orthogonal_regularisation(&net, 1.0, None);
                net.layers[layer].weight.as_mut_slice()[idx] = w0;
                let numeric = (up - down) / (2.0 * eps as f64);
                let analytic = grads.layers[layer].weight.as_slice()[idx] as f64;
                assert!((numeric - analytic).abs() < 1e-3 * (1.0 + numeric.abs()), "{numeric} vs {analytic}");
            }
        }
        // Orthogonal rows cost nothing.
        let mut identity = net.clone();
        identity.layers[0].weight = DMatrix::from_fn(6, 4, |i, j| if i == j { 1.0 } else { 0.0 });
        identity.layers[1].weight = DMatrix::from_fn(3, 6, |i, j| if i == j { 2.0 } else { 0.0 });
        assert_eq!(orthogonal_regularisation(&identity, 1.0, None), 0.0);
    }

    #[test]
    fn bad_configurations_name_the_field() {
        let err = ValueDiceConfig { gamma: 1.0, ..Default::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("gamma"), "{err}");
        let err = ValueDiceConfig { policy_lr: -1.0, ..Default::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("policy_lr"), "{err}");
    }
}
