//! CSIL (Watson, Huang & Heess, NeurIPS 2023), offline: a reward from a behavioural-cloning
//! policy alone. In entropy-regularised RL the optimal policy is π(a|s) ∝ p(a|s) exp(Q(s,a)/α),
//! so the log ratio α (log π − log p) is a shaped reward for which π is optimal (the "coherent"
//! reward). CSIL therefore fits π by maximum likelihood on the demonstrations and exports
//! ```text
//! r(s, a) = (1/d_a) (log π(a|s) − log p(a))
//! ```
//! For this to be a reward off the demonstrations too, π must return to its prior there (so the
//! reward returns to 0) instead of extrapolating a confident mean and a vanishing variance, as a
//! plain heteroscedastic MLP does. The paper asks for a policy with stationary features, whose
//! predictive distribution away from the data is the prior's. Here the features are the radial
//! functions of a stationary (squared-exponential) kernel centred on the demonstrations' states,
//! and both the mean and the log-std are linear in them without a bias, so the policy is exactly
//! the prior where every feature has vanished ([`crate::reward::StationaryPolicy`]):
//! ```text
//! φ_k(s) = exp(−‖s̃ − c_k‖² / 2ℓ²)   c_k: K demonstration states, evenly spaced over D_E; s̃ standardised
//! ℓ      = lengthscale_scale × the median distance between centres (the kernel's median heuristic)
//! μ(s) = W_μ φ(s),  log σ(s) = log σ_p + L tanh(W_ρ φ(s) / L)
//! π: u ~ N(μ, σ²), a = tanh(u);   p: u ~ N(0, σ_p²), a = tanh(u)   (the squash cancels in the ratio)
//! L(W) = mean over D_E of (1/d) Σ_i [ (u_i − μ_i)² / 2σ_i² + log σ_i ]  +  (λ/2) ‖W‖²
//! ```
//! The weight decay λ is the Gaussian prior on W of the MAP fit. The features are fixed (a random-
//! feature-style kernel approximation); W is learnt by Adam. The reward is written in the shared
//! format ([`crate::reward::RewardForm::PolicyRatio`]), so SAC, the audit and `bicql run` use it
//! exactly like BiCQL-ML's. Checkpoints hold W, Adam's moments and the random stream, so a killed
//! run resumes to the same files.
//!
//! Raw, the reward is 0 wherever π is the prior (off the demonstrations), positive where π makes
//! the action likelier than the prior does. SAC's default non-negative scaling moves the zero to
//! the reward's minimum on the data, so off the data it then pays −min/std, more than the worst
//! demonstrated step; `--reward-scaling raw` keeps CSIL's own convention.

use crate::dataset::Dataset;
use crate::nn::gemm::{gemm, Op};
use crate::nn::{Adam, AdamConfig, NamedTensor, NnError};
use crate::reward::{RewardModel, RewardNets, StationaryPolicy};
use crate::store::{self, CheckpointKind, OpenError, RunFolder, Start, StoreError};
use bicql_envs::Task;
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Every hyperparameter of CSIL. In JSON any field may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CsilConfig {
    /// Gradient steps of the maximum-likelihood fit.
    pub steps: usize,
    /// Demonstration transitions per step.
    pub batch_size: usize,
    /// Adam learning rate of W.
    pub lr: f64,
    /// K, the number of radial features (at most the demonstrations' transitions).
    pub centres: usize,
    /// ℓ as a multiple of the median distance between centres (standardised units).
    pub lengthscale_scale: f64,
    /// σ_p, the prior's std of the pre-squash action.
    pub prior_std: f64,
    /// L: log σ stays within log σ_p ± L.
    pub log_std_range: f64,
    /// λ, the Gaussian prior's weight on W.
    pub weight_decay: f64,
    /// Append the loss to `losses.csv` every this many steps (and at the end).
    pub log_every: usize,
    /// Write a checkpoint every this many steps (0: none).
    pub checkpoint_every: usize,
    /// Seed of the batch sampling.
    pub seed: u64,
}

impl Default for CsilConfig {
    fn default() -> Self {
        CsilConfig {
            steps: 20_000,
            batch_size: 256,
            lr: 1e-3,
            centres: 1024,
            lengthscale_scale: 0.25,
            prior_std: 1.0,
            log_std_range: 5.0,
            weight_decay: 1e-4,
            log_every: 1_000,
            checkpoint_every: 5_000,
            seed: 0,
        }
    }
}

impl CsilConfig {
    /// CSIL at a compute budget: 2k steps (quick), 20k (default and full: it takes a minute or two).
    pub fn for_budget(budget: crate::budget::Budget) -> CsilConfig {
        match budget {
            crate::budget::Budget::Quick => CsilConfig { steps: 2_000, ..CsilConfig::default() },
            crate::budget::Budget::Default | crate::budget::Budget::Full => CsilConfig::default(),
        }
    }

    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), CsilError> {
        let bad = |field: &str, why: String| Err(CsilError::Config(format!("{field} {why}")));
        if self.steps == 0 || self.batch_size == 0 || self.centres == 0 || self.log_every == 0 {
            return bad("steps, batch_size, centres and log_every", "must be at least 1".into());
        }
        if let Some(why) = crate::nn::batch_problem(self.batch_size) {
            return bad("batch_size", why);
        }
        if self.centres > crate::nn::MAX_WIDTH {
            return bad(
                "centres",
                format!("is {}; at most {} (a layer of the policy)", self.centres, crate::nn::MAX_WIDTH),
            );
        }
        for (field, v) in [
            ("lr", self.lr),
            ("lengthscale_scale", self.lengthscale_scale),
            ("prior_std", self.prior_std),
            ("log_std_range", self.log_std_range),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("is {v}; it must be a positive number"));
            }
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("weight_decay", format!("is {}; it must be a non-negative number", self.weight_decay));
        }
        Ok(())
    }
}

/// Why CSIL stopped.
#[derive(Debug, Error)]
pub enum CsilError {
    /// A value of the [`CsilConfig`] is out of range (the message names the field).
    #[error("invalid CSIL configuration: {0}")]
    Config(String),
    /// The dataset does not fit the task or holds too few transitions.
    #[error("{0}")]
    Data(String),
    /// The optimiser's state does not fit the policy.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// The output folder is locked by another process, or a file of it could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The loss of a batch is not finite.
    #[error("CSIL diverged at step {step}: the loss is not finite")]
    Diverged {
        /// The gradient step (from 1) whose loss was not finite.
        step: usize,
    },
    /// A start was refused (a resume without a checkpoint or of another configuration, a fresh
    /// start over a run), or the checkpoint's tensors do not fit the policy.
    #[error("cannot resume from {dir}: {why}")]
    Resume {
        /// The output folder, or the checkpoint's folder.
        dir: PathBuf,
        /// Why.
        why: String,
    },
}

impl From<OpenError> for CsilError {
    fn from(e: OpenError) -> Self {
        match e {
            OpenError::Store(e) => CsilError::Store(e),
            OpenError::Refused { dir, why } => CsilError::Resume { dir, why },
        }
    }
}

/// The policy before its fit (W = 0: the prior everywhere), from the states `states` (raw, one
/// per demonstration transition): standardisation, evenly spaced centres, ℓ by the median heuristic.
pub fn initial_policy(states: &[&[f32]], act_dim: usize, config: &CsilConfig) -> Result<StationaryPolicy, String> {
    let (n, o) = (states.len(), states.first().map_or(0, |s| s.len()));
    if n < 2 || o == 0 {
        return Err(format!("CSIL needs at least 2 demonstration transitions with observations, got {n}"));
    }
    let mean: Vec<f64> = (0..o).map(|k| states.iter().map(|s| s[k] as f64).sum::<f64>() / n as f64).collect();
    let std: Vec<f64> = (0..o)
        .map(|k| (states.iter().map(|s| (s[k] as f64 - mean[k]).powi(2)).sum::<f64>() / n as f64).sqrt())
        .collect();
    let floor = (1e-3 * std.iter().sum::<f64>() / o as f64).max(1e-6);
    let obs_std: Vec<f32> = std.iter().map(|&s| s.max(floor) as f32).collect();
    let obs_mean: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
    let k = config.centres.min(n);
    let centres = DMatrix::from_fn(o, k, |r, c| (states[c * n / k][r] - obs_mean[r]) / obs_std[r]);
    let mut distances = Vec::with_capacity(k * (k - 1) / 2);
    for a in 0..k {
        for b in a + 1..k {
            distances.push((centres.column(a) - centres.column(b)).norm() as f64);
        }
    }
    distances.sort_by(f64::total_cmp);
    let median = distances.get(distances.len() / 2).copied().unwrap_or(0.0);
    let lengthscale = (config.lengthscale_scale * median) as f32;
    if !(lengthscale.is_finite() && lengthscale > 0.0) {
        return Err("the demonstrations' states are all the same: the kernel's width comes out 0".into());
    }
    Ok(StationaryPolicy {
        obs_mean,
        obs_std,
        centres,
        lengthscale,
        weights: DMatrix::zeros(2 * act_dim, k),
        prior_std: config.prior_std as f32,
        log_std_range: config.log_std_range as f32,
    })
}

/// The loss L(W) of the batch (`obs` `o × n`, `actions` `d × n`) and dL/dW.
pub fn loss_and_gradient(
    policy: &StationaryPolicy,
    obs: &DMatrix<f32>,
    actions: &DMatrix<f32>,
    weight_decay: f64,
) -> (f64, DMatrix<f32>) {
    let (n, d) = (obs.ncols(), policy.act_dim());
    let out = policy.forward(obs);
    let mut loss = 0.0f64;
    let mut d_head = DMatrix::<f32>::zeros(2 * d, n);
    let norm = 1.0 / (n * d) as f64;
    for j in 0..n {
        for i in 0..d {
            let u = StationaryPolicy::pre_squash(actions[(i, j)]);
            let (mu, log_std) = (out.mean[(i, j)] as f64, out.log_std[(i, j)] as f64);
            let z = (u - mu) / log_std.exp();
            loss += (0.5 * z * z + log_std) * norm;
            // d/dμ = −z/σ;  d/dlog σ = 1 − z²,  dlog σ/dρ = 1 − tanh²(ρ/L).
            d_head[(i, j)] = (-z / log_std.exp() * norm) as f32;
            let t = out.tanh_raw[(i, j)] as f64;
            d_head[(d + i, j)] = ((1.0 - z * z) * (1.0 - t * t) * norm) as f32;
        }
    }
    loss += 0.5 * weight_decay * policy.weights.iter().map(|&w| (w as f64).powi(2)).sum::<f64>();
    let mut grad = policy.weights.map(|w| weight_decay as f32 * w);
    gemm(1.0, &d_head, Op::Id, &out.features, Op::Tr, 1.0, &mut grad);
    (loss, grad)
}

/// The policy and its optimiser.
struct Learner {
    policy: StationaryPolicy,
    adam: Adam,
    weight_decay: f64,
}

impl Learner {
    /// One Adam step on the batch; returns its loss (no step when it is not finite).
    fn step(&mut self, obs: &DMatrix<f32>, actions: &DMatrix<f32>) -> Result<f64, NnError> {
        let (loss, grad) = loss_and_gradient(&self.policy, obs, actions, self.weight_decay);
        if loss.is_finite() {
            self.adam.step([self.policy.weights.as_mut_slice()], [grad.as_slice()])?;
        }
        Ok(loss)
    }
}

/// Fits a [`StationaryPolicy`] to demonstrations given as `(state, action)` slices, without a
/// task or an output folder (the library's core of [`train`]); `steps` Adam steps from `rng`.
///
/// ```
/// use bicql_core::csil::{fit, CsilConfig};
/// let states: Vec<Vec<f32>> = (0..100).map(|i| vec![i as f32 / 50.0 - 1.0]).collect();
/// let actions: Vec<Vec<f32>> = states.iter().map(|s| vec![0.5 * s[0]]).collect();
/// let config = CsilConfig { steps: 200, centres: 32, lr: 1e-2, ..CsilConfig::default() };
/// let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
/// let policy = fit(&states, &actions, &config, &mut rng)?;
/// let r = policy.evaluate(&nalgebra::DMatrix::from_column_slice(2, 1, &[0.0, 0.0]));
/// assert!(r[0] > 0.0); // the demonstrated action is likelier under π than under the prior
/// # Ok::<(), bicql_core::csil::CsilError>(())
/// ```
pub fn fit(
    states: &[Vec<f32>],
    actions: &[Vec<f32>],
    config: &CsilConfig,
    rng: &mut ChaCha8Rng,
) -> Result<StationaryPolicy, CsilError> {
    config.validate()?;
    let views: Vec<&[f32]> = states.iter().map(|s| s.as_slice()).collect();
    let d = actions.first().map_or(0, |a| a.len());
    let policy = initial_policy(&views, d, config).map_err(CsilError::Data)?;
    let mut learner = Learner {
        policy,
        adam: Adam::new(AdamConfig { lr: config.lr, ..AdamConfig::default() }),
        weight_decay: config.weight_decay,
    };
    let (o, n) = (views[0].len(), config.batch_size);
    for step in 1..=config.steps {
        let rows: Vec<usize> = (0..n).map(|_| rng.gen_range(0..states.len())).collect();
        let obs = DMatrix::from_fn(o, n, |r, c| states[rows[c]][r]);
        let act = DMatrix::from_fn(d, n, |r, c| actions[rows[c]][r]);
        if !learner.step(&obs, &act)?.is_finite() {
            return Err(CsilError::Diverged { step });
        }
    }
    Ok(learner.policy)
}

/// CSIL's training step on random data of `task`'s sizes, for `bicql bench peers`: `steps` steps
/// per window, best of `windows` windows, on the current rayon pool. Returns (steps per second,
/// GEMM flops of one step: the centres' cross term, the head, its weight gradient).
pub fn bench_steps(task: Task, config: &CsilConfig, steps: usize, windows: usize) -> (f64, f64) {
    let (o, d, n) = (task.observation_dim(), task.action_dim(), config.batch_size);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let states: Vec<Vec<f32>> =
        (0..config.centres.max(2)).map(|_| (0..o).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect();
    let views: Vec<&[f32]> = states.iter().map(|s| s.as_slice()).collect();
    let policy = initial_policy(&views, d, config).expect("benchmark sizes are valid");
    let k = policy.centres.ncols();
    let mut learner = Learner {
        policy,
        adam: Adam::new(AdamConfig { lr: config.lr, ..AdamConfig::default() }),
        weight_decay: config.weight_decay,
    };
    let obs = DMatrix::from_fn(o, n, |_, _| rng.gen_range(-1.0f32..1.0));
    let actions = DMatrix::from_fn(d, n, |_, _| rng.gen_range(-0.9f32..0.9));
    let mut run = |steps: usize| {
        for _ in 0..steps {
            learner.step(&obs, &actions).expect("benchmark step");
        }
    };
    run(steps.min(10));
    let best = (0..windows)
        .map(|_| {
            let t = std::time::Instant::now();
            run(steps);
            steps as f64 / t.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max);
    let flops = crate::nn::gemm::flops(k, n, o) + 2.0 * crate::nn::gemm::flops(2 * d, n, k);
    (best, flops)
}

/// One row of `losses.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CsilLog {
    /// Gradient steps taken.
    pub step: usize,
    /// L(W) of the step's batch.
    pub loss: f64,
    /// The mean reward (1/d)(log π − log p) of that batch: how much likelier than the prior π
    /// makes the demonstrated actions, per action dimension.
    pub reward_on_batch: f64,
}

/// What a finished run reports (also `summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CsilSummary {
    /// The task's Gymnasium id, e.g. `Hopper-v4`.
    pub task: String,
    /// Demonstration transitions the policy was fitted on.
    pub expert_transitions: usize,
    /// Every logged loss, in step order.
    pub logs: Vec<CsilLog>,
    /// The reward's folder (`out/reward`), loadable with [`RewardModel::load`]; written only when
    /// the run reached `steps`.
    pub reward_dir: PathBuf,
}

/// How [`train`] is to run.
#[derive(Debug, Clone, Default)]
pub struct CsilOptions {
    /// Continue from the latest checkpoint in the output folder.
    pub resume: bool,
    /// Stop (as if killed) after this step, having written whatever falls due at it.
    pub stop_at: Option<usize>,
}

/// CSIL's checkpoints (a resume may change only the number of steps).
const CHECKPOINT: CheckpointKind<CsilConfig> =
    CheckpointKind { learner: "CSIL", format: 1, may_change: "steps", adopt: |saved, now| saved.steps = now.steps };

/// What of the training loop a checkpoint holds.
#[derive(Serialize, Deserialize)]
struct LoopState {
    step: usize,
    rng: ChaCha8Rng,
    logs: Vec<CsilLog>,
}

/// Adam's moments, the learner's part of a checkpoint.
#[derive(Serialize, Deserialize)]
struct LearnerState {
    adam: Adam,
}

fn logs_csv(logs: &[CsilLog]) -> String {
    let mut csv = String::from("step,loss,reward_on_batch\n");
    for l in logs {
        csv.push_str(&format!("{},{},{}\n", l.step, l.loss, l.reward_on_batch));
    }
    csv
}

/// Fits CSIL's policy on the expert transitions of `data` (all of it when none are marked) for
/// `task`, writing `config.json`, `losses.csv`, `checkpoints/`, `reward/` and `summary.json` into `out`.
///
/// ```no_run
/// use bicql_core::{csil, dataset::Dataset};
/// let data = Dataset::read_hdf5(std::path::Path::new("demos.hdf5"))?;
/// let summary = csil::train(&data, bicql_envs::Task::Hopper, &csil::CsilConfig::default(),
///                           std::path::Path::new("out/csil"), &Default::default(), &mut |_| {})?;
/// println!("reward in {}", summary.reward_dir.display());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn train(
    data: &Dataset,
    task: Task,
    config: &CsilConfig,
    out: &Path,
    options: &CsilOptions,
    progress: &mut dyn FnMut(&CsilLog),
) -> Result<CsilSummary, CsilError> {
    config.validate()?;
    let rows = data.demonstrations_for(task).map_err(CsilError::Data)?;
    let description = serde_json::json!({ "algorithm": "CSIL (offline)", "task": task.gym_id(), "config": config });
    let (folder, start): (_, Start<LearnerState, LoopState>) =
        RunFolder::open(out, options.resume, CHECKPOINT, config, &description)?;
    let states: Vec<&[f32]> = rows.iter().map(|&i| data.obs(i)).collect();
    let policy = initial_policy(&states, data.act_dim, config).map_err(CsilError::Data)?;
    let mut learner = Learner {
        policy,
        adam: Adam::new(AdamConfig { lr: config.lr, ..AdamConfig::default() }),
        weight_decay: config.weight_decay,
    };
    let mut state = match start {
        Start::Resume(saved) => {
            let refuse = |why: String| CsilError::Resume { dir: saved.dir.clone(), why };
            let w = saved.tensors.iter().find(|t| t.name == "weights").ok_or(refuse("no tensor `weights`".into()))?;
            let shape = vec![learner.policy.weights.nrows(), learner.policy.weights.ncols()];
            if w.shape != shape {
                return Err(refuse(format!("tensor `weights` has shape {:?}, the policy {shape:?}", w.shape)));
            }
            learner.policy.weights = DMatrix::from_row_slice(shape[0], shape[1], &w.data);
            learner.adam = saved.learner.adam;
            store::write_atomic(&out.join("losses.csv"), logs_csv(&saved.state.logs).as_bytes())?;
            saved.state
        }
        Start::Fresh => LoopState { step: 0, rng: ChaCha8Rng::seed_from_u64(config.seed), logs: Vec::new() },
    };

    let (o, d, n) = (data.obs_dim, data.act_dim, config.batch_size);
    let stop = options.stop_at.unwrap_or(config.steps).min(config.steps);
    while state.step < stop {
        state.step += 1;
        let step = state.step;
        let batch: Vec<usize> = (0..n).map(|_| rows[state.rng.gen_range(0..rows.len())]).collect();
        let obs = DMatrix::from_fn(o, n, |r, c| data.obs(batch[c])[r]);
        let actions = DMatrix::from_fn(d, n, |r, c| data.action(batch[c])[r]);
        let loss = learner.step(&obs, &actions)?;
        if !loss.is_finite() {
            return Err(CsilError::Diverged { step });
        }
        if step == config.steps || step % config.log_every == 0 {
            let ratio = learner.policy.log_ratio(&learner.policy.forward(&obs), &actions);
            let reward_on_batch = ratio.iter().map(|&r| r as f64).sum::<f64>() / n as f64;
            let log = CsilLog { step, loss, reward_on_batch };
            state.logs.push(log.clone());
            store::write_atomic(&out.join("losses.csv"), logs_csv(&state.logs).as_bytes())?;
            progress(&log);
        }
        if step == stop || (config.checkpoint_every > 0 && step % config.checkpoint_every == 0) {
            let tensors: Vec<NamedTensor> = learner.policy.named_tensors();
            folder.save(step as u64, &tensors, &LearnerState { adam: learner.adam.clone() }, &state)?;
        }
    }
    let reward_dir = out.join("reward");
    let summary = |logs| CsilSummary {
        task: task.gym_id().into(),
        expert_transitions: rows.len(),
        logs,
        reward_dir: reward_dir.clone(),
    };
    if stop < config.steps {
        return Ok(summary(state.logs));
    }
    let provenance = serde_json::json!({ "algorithm": "CSIL (offline)", "config": config });
    let model = RewardModel::fitted_nets(RewardNets::PolicyRatio(learner.policy), Some(task.name()), provenance, data);
    model.save(&reward_dir)?;
    let summary = summary(state.logs);
    store::write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn the_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let states: Vec<Vec<f32>> = (0..40).map(|_| vec![rng.gen_range(-1.0..1.0), rng.gen_range(-2.0..2.0)]).collect();
        let views: Vec<&[f32]> = states.iter().map(|s| s.as_slice()).collect();
        let config = CsilConfig { centres: 8, lengthscale_scale: 0.5, ..CsilConfig::default() };
        let mut policy = initial_policy(&views, 2, &config).unwrap();
        policy.weights = DMatrix::from_fn(4, 8, |_, _| rng.gen_range(-2.0..2.0));
        let obs = DMatrix::from_fn(2, 12, |r, c| states[c][r]);
        let actions = DMatrix::from_fn(2, 12, |_, _| rng.gen_range(-0.95f32..0.95));
        let (_, grad) = loss_and_gradient(&policy, &obs, &actions, 0.1);
        let h = 1e-2f32;
        let mut worst = 0.0f64;
        for idx in 0..policy.weights.len() {
            let w0 = policy.weights.as_slice()[idx];
            policy.weights.as_mut_slice()[idx] = w0 + h;
            let up = loss_and_gradient(&policy, &obs, &actions, 0.1).0;
            policy.weights.as_mut_slice()[idx] = w0 - h;
            let down = loss_and_gradient(&policy, &obs, &actions, 0.1).0;
            policy.weights.as_mut_slice()[idx] = w0;
            let numeric = (up - down) / (2.0 * h as f64);
            let analytic = grad.as_slice()[idx] as f64;
            worst = worst.max((numeric - analytic).abs() / (1e-2 + numeric.abs()));
        }
        assert!(worst < 2e-2, "largest relative gradient error {worst}");
    }

    /// Actions a = tanh(u), u ~ N(m(s), σ₀²) on s ∈ [−1, 1]: the maximum-likelihood policy is
    /// μ = m, σ = σ₀ on the data; far from it the policy is the prior and the reward exactly 0.
    #[test]
    fn the_fit_recovers_a_known_mean_and_std_and_returns_to_the_prior_off_the_data() {
        let (sigma0, m) = (0.2f64, |s: f64| 0.5 * (2.0 * s).sin());
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let states: Vec<Vec<f32>> = (0..2000).map(|_| vec![rng.gen_range(-1.0f32..1.0)]).collect();
        let actions: Vec<Vec<f32>> = states
            .iter()
            .map(|s| {
                let e: f64 = StandardNormal.sample(&mut rng);
                vec![(m(s[0] as f64) + sigma0 * e).tanh() as f32]
            })
            .collect();
        let config = CsilConfig {
            steps: 4000,
            centres: 64,
            lr: 1e-2,
            lengthscale_scale: 0.3,
            weight_decay: 0.0,
            ..CsilConfig::default()
        };
        let policy = fit(&states, &actions, &config, &mut rng).unwrap();
        for s in [-0.6f32, -0.2, 0.3, 0.7] {
            let out = policy.forward(&DMatrix::from_element(1, 1, s));
            let (mu, sigma) = (out.mean[0] as f64, (out.log_std[0] as f64).exp());
            assert!((mu - m(s as f64)).abs() < 0.05, "at s = {s}: μ = {mu}, expected {}", m(s as f64));
            assert!((sigma / sigma0 - 1.0).abs() < 0.2, "at s = {s}: σ = {sigma}, expected {sigma0}");
        }
        // On the data the demonstrated action is likelier than under the prior.
        let on = policy.evaluate(&DMatrix::from_column_slice(2, 1, &[0.3, (m(0.3)).tanh() as f32]))[0];
        assert!(on > 0.5, "reward of the demonstrated action {on}");
        // Far away: exactly the prior (σ = σ_p, μ = 0), so every action is paid 0.
        let out = policy.forward(&DMatrix::from_element(1, 1, 40.0));
        assert_eq!((out.mean[0], out.log_std[0].exp()), (0.0, config.prior_std as f32));
        for a in [-0.9f32, 0.0, 0.4] {
            assert_eq!(policy.evaluate(&DMatrix::from_column_slice(2, 1, &[40.0, a]))[0], 0.0);
        }
    }

    #[test]
    fn bad_configurations_name_the_field() {
        let err = CsilConfig { prior_std: 0.0, ..Default::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("prior_std"), "{err}");
        let err = CsilConfig { weight_decay: -1.0, ..Default::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("weight_decay"), "{err}");
    }
}
