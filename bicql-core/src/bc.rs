//! Behavioural cloning, the first baseline of the paper's table: regress the expert's actions.
//!
//! The policy is the same tanh-squashed Gaussian MLP SAC trains (so `bicql eval` and every tool
//! that reads a policy folder work on it), fitted on D_E alone by least squares on its
//! deterministic action:
//! ```text
//! L_BC = mean over (s, a) in D_E of  Σ_k ( tanh(μ_k(s)) − a_k )²
//! ```
//! The log-std outputs get no gradient (a deterministic policy is what is evaluated). Like
//! BiCQL-ML it never sees the true reward or the simulator while learning; the true return is
//! measured afterwards, every `eval_every` steps, with the protocol of the rest of bicql
//! (deterministic episodes from [`crate::eval::EVAL_SEED_BASE`]). A run is short (seconds to a
//! minute), so it keeps no checkpoints: a killed run is run again, and with the same seed it
//! gives the same files (on any thread count).

use crate::dataset::Dataset;
use crate::eval::{evaluate_summary, EVAL_SEED_BASE};
use crate::nn::{Adam, AdamConfig, GradMode, InputGrad, MlpTape, NnError};
use crate::policy::Policy;
use crate::store::{self, StoreError};
use crate::tensorboard::EventLog;
use bicql_envs::{EnvError, Task};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Every hyperparameter of behavioural cloning. In JSON any field may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    /// Gradient steps.
    pub steps: usize,
    /// Expert transitions per step.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Hidden widths of the policy (SAC's actor: 256 × 256).
    pub hidden: Vec<usize>,
    /// Measure the true return every this many steps (and at the end); 0: only at the end.
    pub eval_every: usize,
    /// Deterministic episodes per measurement.
    pub eval_episodes: usize,
    /// Seed of the initial weights and of the batch sampling.
    pub seed: u64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            steps: 20_000,
            batch_size: 256,
            lr: 3e-4,
            hidden: vec![256, 256],
            eval_every: 5_000,
            eval_episodes: 10,
            seed: 0,
        }
    }
}

impl BcConfig {
    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), BcError> {
        if self.steps == 0 || self.batch_size == 0 || self.eval_episodes == 0 || self.hidden.contains(&0) {
            return Err(BcError::Config(
                "steps, batch_size, eval_episodes and hidden widths must be at least 1".into(),
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(BcError::Config(format!("lr is {}; it must be a positive number", self.lr)));
        }
        if let Some(why) = crate::nn::hidden_problem(&self.hidden) {
            return Err(BcError::Config(format!("hidden {why}")));
        }
        if let Some(why) = crate::nn::batch_problem(self.batch_size) {
            return Err(BcError::Config(format!("batch_size {why}")));
        }
        Ok(())
    }

    /// Behavioural cloning at a compute budget (the same at default and full: it takes a minute).
    pub fn for_budget(budget: crate::budget::Budget) -> BcConfig {
        match budget {
            crate::budget::Budget::Quick => BcConfig { steps: 2_000, eval_every: 0, ..BcConfig::default() },
            crate::budget::Budget::Default | crate::budget::Budget::Full => BcConfig::default(),
        }
    }
}

/// Why behavioural cloning stopped.
#[derive(Debug, Error)]
pub enum BcError {
    /// A value of the [`BcConfig`] is out of range (the message names the field).
    #[error("invalid BC configuration: {0}")]
    Config(String),
    /// The dataset does not fit the task (other observation or action sizes) or holds no
    /// transitions.
    #[error("{0}")]
    Data(String),
    /// The policy network could not be built, or the optimiser's state does not fit it.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// The simulator failed while the true return was measured.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The output folder is locked by another process, or a file of it could not be written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The loss of a batch is not finite (NaN or infinite).
    #[error("BC diverged at step {step}: the loss is not finite")]
    Diverged {
        /// The gradient step (from 1) whose loss was not finite; no weight was updated in it.
        step: usize,
    },
}

/// One row of `evals.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcEval {
    /// Gradient steps taken when the return was measured.
    pub step: usize,
    /// Mean squared action error on the last batch.
    pub loss: f64,
    /// Mean true (undiscounted) return of the deterministic episodes.
    pub mean_return: f64,
    /// Population standard deviation (÷ n) of those returns.
    pub std_return: f64,
    /// Mean episode length, in steps.
    pub mean_length: f64,
}

/// What a finished run reports (also `summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcSummary {
    /// The task's Gymnasium id, e.g. `Hopper-v4`.
    pub task: String,
    /// Demonstration transitions the policy was fitted on.
    pub expert_transitions: usize,
    /// Every measurement of the true return, in step order (the last one at the end of training).
    pub evals: Vec<BcEval>,
    /// The trained policy's folder (`out/policy`), loadable with [`Policy::load`].
    pub policy_dir: PathBuf,
}

/// Trains BC on the expert transitions of `data` (all of it when none are marked) for `task`,
/// writing `config.json`, `evals.csv`, `policy/` and `summary.json` into `out`.
///
/// ```no_run
/// use bicql_core::{bc, dataset::Dataset};
/// let data = Dataset::read_hdf5(std::path::Path::new("demos.hdf5"))?;
/// let summary = bc::train(&data, bicql_envs::Task::Hopper, &bc::BcConfig::default(),
///                         std::path::Path::new("out/bc"), &mut |_| {})?;
/// println!("final true return {:.1}", summary.evals.last().unwrap().mean_return);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn train(
    data: &Dataset,
    task: Task,
    config: &BcConfig,
    out: &Path,
    progress: &mut dyn FnMut(&BcEval),
) -> Result<BcSummary, BcError> {
    config.validate()?;
    let rows = data.demonstrations_for(task).map_err(BcError::Data)?;
    let (o, d) = (task.observation_dim(), task.action_dim());
    let _lock = store::OutputLock::acquire(out)?;
    store::write_json(
        &out.join("config.json"),
        &serde_json::json!({ "algorithm": "BC", "task": task.gym_id(), "config": config }),
    )?;

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut policy = Policy::new(task.name(), o, d, &config.hidden, &mut rng)?;
    let mut adam = Adam::new(AdamConfig { lr: config.lr, ..AdamConfig::default() });
    let mut grads = policy.net.zero_grads();
    let mut tape = MlpTape::default();
    let n = config.batch_size;
    let (mut obs, mut actions) = (DMatrix::<f32>::zeros(o, n), DMatrix::<f32>::zeros(d, n));
    let mut d_head = DMatrix::<f32>::zeros(2 * d, n);
    let mut evals = Vec::new();
    let mut csv = String::from("step,loss,mean_return,std_return,mean_length\n");
    // BC starts afresh every time (no checkpoints), so its event log does too.
    let events = EventLog::open(out, None).map_err(StoreError::from)?;
    for step in 1..=config.steps {
        for j in 0..n {
            let i = rows[rng.gen_range(0..rows.len())];
            obs.column_mut(j).copy_from_slice(data.obs(i));
            actions.column_mut(j).copy_from_slice(data.action(i));
        }
        // dL/dμ = 2 (tanh μ − a)(1 − tanh² μ) / n; the log-std rows stay 0.
        let head = policy.net.forward(&obs, &mut tape);
        let mut loss = 0.0f64;
        for j in 0..n {
            for k in 0..d {
                let t = head[(k, j)].tanh();
                let err = t - actions[(k, j)];
                loss += (err * err) as f64;
                d_head[(k, j)] = 2.0 * err * (1.0 - t * t) / n as f32;
            }
        }
        loss /= n as f64;
        if !loss.is_finite() {
            return Err(BcError::Diverged { step });
        }
        policy.net.backward(&mut tape, &d_head, &mut grads, GradMode::Overwrite, InputGrad::Skip);
        adam.step_mlp(&mut policy.net, &grads)?;

        let measure = step == config.steps || (config.eval_every > 0 && step % config.eval_every == 0);
        if measure {
            let s = evaluate_summary(&policy, task, config.eval_episodes, EVAL_SEED_BASE)?;
            let e =
                BcEval { step, loss, mean_return: s.mean_return, std_return: s.std_return, mean_length: s.mean_length };
            csv.push_str(&format!("{},{},{},{},{}\n", e.step, e.loss, e.mean_return, e.std_return, e.mean_length));
            store::write_atomic(&out.join("evals.csv"), csv.as_bytes())?;
            let values = [
                ("bc/loss", e.loss),
                ("bc/mean_return", e.mean_return),
                ("bc/std_return", e.std_return),
                ("bc/mean_length", e.mean_length),
            ];
            events.scalars(step as u64, &values).map_err(StoreError::from)?;
            progress(&e);
            evals.push(e);
        }
    }
    let t = &mut policy.card.training;
    t.insert("algorithm".into(), serde_json::json!("BC"));
    t.insert("gradient_steps".into(), serde_json::json!(config.steps));
    t.insert("expert_transitions".into(), serde_json::json!(rows.len()));
    t.insert("seed".into(), serde_json::json!(config.seed));
    let policy_dir = out.join("policy");
    policy.save(&policy_dir)?;
    let summary = BcSummary { task: task.gym_id().into(), expert_transitions: rows.len(), evals, policy_dir };
    store::write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}
