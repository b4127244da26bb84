//! DAC, Discriminator-Actor-Critic (Kostrikov et al. 2019): the paper's online adversarial
//! baseline. A discriminator D(s, a) learns to tell the demonstrations from the agent's replay
//! buffer; the agent (SAC here, TD3 in the original) is trained on a reward of its logit, which
//! is recomputed for every sampled batch, so the agent always chases the current discriminator:
//! ```text
//! L(D) = mean_{D_E} softplus(−D(s, a)) + mean_{replay} softplus(D(s, a))          (cross-entropy)
//!      + λ · mean_{x̂} (‖∇ₓ D(x̂)‖ − 1)²,   x̂ = ε x_replay + (1 − ε) x_E,  ε ~ U(0, 1)   (gradient penalty)
//! r(s, a) = log σ(D) − log(1 − σ(D)) = D(s, a)       (the paper's form, either sign: the default)
//!      or   −log(1 − σ(D)) = softplus(D(s, a)) ≥ 0     (GAIL's form: pays every step, a survival bonus)
//!      or   log σ(D) = −softplus(−D(s, a)) ≤ 0         (charges every step: an early-ending bias)
//! ```
//! One discriminator step before each SAC update, on a batch from each side, with the defaults of
//! the authors' code: Adam at 1e-3, λ = 10, 256×256 hidden units.
//!
//! **Absorbing states**, the paper's fix for the two biased forms: a terminal transition leads to
//! an absorbing state (zeros, with an indicator entry that is 0 for every real state and 1 there)
//! that leads to itself, and the agent bootstraps through it ([`crate::sac::store_transition`]),
//! so ending an episode is worth what the discriminator pays the absorbing state forever, learnt
//! like any other reward: the demonstrations' terminal transitions put the absorbing state on
//! the expert's side, the agent's on the replay side. The discriminator and the critics take the
//! indicator; the actor does not (it never acts there), so the policy folder is like any other.
//! This is the default ([`DacConfig::absorbing_states`]).
//!
//! Without absorbing states (the option this module had before them; a configuration written
//! then, without the fields, still means it) a terminal transition ends the bootstrap, so the end
//! of an episode is worth 0; with the logit form the agent's own steps are then paid less than 0
//! as soon as the discriminator tells them apart, and falling over becomes the way to stop paying:
//! measured on Hopper with 10 trajectories, the agent learned twice within 100k env steps to fall
//! at once (evaluation episodes of 8–12 steps at 30–40k and at 80–90k, between returns of 3053
//! and 2771); with `−log(1 − D)` no evaluation episode was shorter than 112 steps and the run
//! ended at the expert's return. That is why that variant paid `−log(1 − D) ≥ 0`.
//!
//! Departures, on purpose:
//! * ReLU hidden layers (the original uses tanh): the gradient penalty's own gradient is then
//!   exact with [`Mlp::input_gradient_penalty`] (piecewise-linear net), gradient-checked there.
//! * Uniformly initialised layers (PyTorch's default) rather than orthogonal ones.
//! * SAC as the agent (TD3 in the original).
//!
//! The discriminator's weights, Adam state and random stream live in SAC's checkpoints
//! ([`crate::reward::RewardSource::checkpoint`]), so a killed run resumes to the same bits.
//!
//! ```no_run
//! use bicql_core::{dac, dataset::Dataset, sac::SacConfig};
//! use bicql_envs::Task;
//! let data = Dataset::read_hdf5(std::path::Path::new("demos.hdf5"))?;
//! let sac = SacConfig { total_steps: 300_000, ..SacConfig::preset(Task::Hopper) };
//! let summary = dac::train(&data, Task::Hopper, &sac, &dac::DacConfig::default(),
//!                          std::path::Path::new("out/dac"), &Default::default(), &mut |_| {})?;
//! println!("last true return {:?}", summary.last_eval);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::dataset::Dataset;
use crate::nn::{
    serial, Activation, Adam, AdamConfig, GradMode, Init, InputGrad, Mlp, MlpGrads, MlpTape, NamedTensor, NnError,
};
use crate::replay_buffer::{Batch, ReplayBuffer};
use crate::reward::RewardSource;
use crate::sac::{self, Progress, SacConfig, SacError, SacSummary, TrainOptions};
use crate::store;
use bicql_envs::Task;
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The discriminator's hyperparameters (the agent's are a [`SacConfig`]). In JSON any field may
/// be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DacConfig {
    /// Adam learning rate of the discriminator.
    pub lr: f64,
    /// Weight λ of the gradient penalty.
    pub gradient_penalty: f64,
    /// Transitions from each side (demonstrations, replay) per discriminator step.
    pub batch_size: usize,
    /// Hidden widths of the discriminator.
    pub hidden: Vec<usize>,
    /// Seed of the discriminator's initial weights and of its sampling.
    pub seed: u64,
    /// The agent's reward as a function of the logit. Left out of a JSON configuration: the
    /// form before absorbing states existed, `non-negative`, so earlier runs resume as they were
    /// ([`DacConfig::default`] has the paper's, `logit`).
    #[serde(default = "earlier_reward")]
    pub reward: DacReward,
    /// The absorbing-state wrapper (module docs). Left out of a JSON configuration: off, as
    /// before it existed ([`DacConfig::default`] has it on).
    #[serde(default)]
    pub absorbing_states: bool,
}

/// The reward form of configurations written before [`DacConfig::absorbing_states`] existed.
fn earlier_reward() -> DacReward {
    DacReward::NonNegative
}

/// The agent's reward as a function of the discriminator's logit D(s, a).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DacReward {
    /// `−log(1 − σ(D)) = softplus(D)`: never negative, so no step is worth less than ending the
    /// episode (GAIL's form; the authors' `gail` option).
    NonNegative,
    /// `log σ(D) − log(1 − σ(D)) = D`: the paper's form (also AIRL's), of either sign; with
    /// absorbing states the end of an episode is paid its learnt value.
    #[default]
    Logit,
    /// `log σ(D) = −softplus(−D)`: never positive, so every step costs (the form whose bias
    /// toward ending episodes early the paper shows).
    LogD,
}

impl DacReward {
    /// The reward of a logit.
    pub fn of(self, logit: f32) -> f32 {
        match self {
            DacReward::NonNegative => logit.max(0.0) + (-logit.abs()).exp().ln_1p(),
            DacReward::Logit => logit,
            DacReward::LogD => logit.min(0.0) - (-logit.abs()).exp().ln_1p(),
        }
    }

    fn describe(self) -> &'static str {
        match self {
            DacReward::NonNegative => "−log(1 − D)",
            DacReward::Logit => "the logit",
            DacReward::LogD => "log D",
        }
    }
}

impl Default for DacConfig {
    fn default() -> Self {
        DacConfig {
            lr: 1e-3,
            gradient_penalty: 10.0,
            batch_size: 256,
            hidden: vec![256, 256],
            seed: 0,
            reward: DacReward::Logit,
            absorbing_states: true,
        }
    }
}

impl DacConfig {
    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!("lr is {}; it must be a positive number", self.lr));
        }
        if !(self.gradient_penalty.is_finite() && self.gradient_penalty >= 0.0) {
            return Err(format!("gradient_penalty is {}; it must be a non-negative number", self.gradient_penalty));
        }
        if let Some(why) = crate::nn::batch_problem(self.batch_size) {
            return Err(format!("batch_size {why}"));
        }
        if let Some(why) = crate::nn::hidden_problem(&self.hidden) {
            return Err(format!("hidden {why}"));
        }
        Ok(())
    }
}

/// What the discriminator's learning state holds besides its weights.
#[derive(Serialize, Deserialize)]
struct DiscriminatorState {
    adam: Adam,
    rng: ChaCha8Rng,
    steps: u64,
}

/// The discriminator D(s, a) as a [`RewardSource`] that learns online: the reward is
/// [`DacConfig::reward`] of its logit.
#[derive(Clone)]
pub struct Discriminator {
    net: Mlp,
    adam: Adam,
    grads: MlpGrads,
    penalty_grads: MlpGrads,
    tape: MlpTape,
    penalty_tape: MlpTape,
    /// The demonstrations' (s, a), one per column.
    expert: DMatrix<f32>,
    replay_batch: Batch,
    rng: ChaCha8Rng,
    steps: u64,
    config: DacConfig,
    description: String,
    obs_dim: usize,
}

impl Discriminator {
    /// A fresh discriminator for `task` on the demonstrations of `data` (all of it when no
    /// expert subset is marked).
    pub fn new(data: &Dataset, task: Task, config: &DacConfig) -> Result<Discriminator, String> {
        let rows = data.demonstrations_for(task)?;
        let mut d = Self::from_state_actions(data.state_actions(&rows), task, config)?;
        if config.absorbing_states {
            // Each demonstration that ends in a terminal state also shows the absorbing state,
            // as the agent's replay does (its self-loop, action 0).
            let ends = rows.iter().filter(|&&i| data.terminals[i]).count();
            let (width, n) = (d.expert.nrows(), d.expert.ncols());
            let o = task.observation_dim();
            d.expert = d.expert.clone().resize_horizontally(n + ends, 0.0);
            for k in 0..ends {
                d.expert[(o, n + k)] = 1.0;
            }
            debug_assert_eq!(width, o + 1 + task.action_dim());
        }
        Ok(d)
    }

    /// A fresh discriminator for `task` against the demonstrations' `(s, a)`, one per column
    /// (`(obs + act) × n`; with absorbing states each gets the indicator 0).
    pub fn from_state_actions(expert: DMatrix<f32>, task: Task, config: &DacConfig) -> Result<Discriminator, String> {
        config.validate().map_err(|e| format!("invalid DAC configuration: {e}"))?;
        let (o, d) = (task.observation_dim(), task.action_dim());
        if expert.nrows() != o + d || expert.ncols() == 0 {
            return Err(format!(
                "the demonstrations are {} × {}, {} needs {} rows (obs + action) and at least one column",
                expert.nrows(),
                expert.ncols(),
                task.gym_id(),
                o + d
            ));
        }
        // With absorbing states the states carry the indicator (0 for every demonstration here).
        let o_in = o + usize::from(config.absorbing_states);
        let expert = if config.absorbing_states {
            DMatrix::from_fn(o_in + d, expert.ncols(), |r, c| match r {
                r if r < o => expert[(r, c)],
                r if r == o => 0.0,
                r => expert[(r - 1, c)],
            })
        } else {
            expert
        };
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let sizes: Vec<usize> = std::iter::once(o_in + d).chain(config.hidden.iter().copied()).chain([1]).collect();
        let net = Mlp::new(&sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng)
            .map_err(|e| e.to_string())?;
        let widths: Vec<String> = config.hidden.iter().map(|h| h.to_string()).collect();
        let description = format!(
            "{} of a DAC discriminator ({} ReLU, lr {}, gradient penalty {}, batch {}, seed {}) \
             trained online against {} demonstrations of {}{}",
            config.reward.describe(),
            widths.join("×"),
            config.lr,
            config.gradient_penalty,
            config.batch_size,
            config.seed,
            expert.ncols(),
            task.gym_id(),
            if config.absorbing_states { ", with absorbing states" } else { "" }
        );
        Ok(Discriminator {
            grads: net.zero_grads(),
            penalty_grads: net.zero_grads(),
            net,
            adam: Adam::new(AdamConfig { lr: config.lr, ..AdamConfig::default() }),
            tape: MlpTape::default(),
            penalty_tape: MlpTape::default(),
            expert,
            replay_batch: Batch::zeros(o_in, d, config.batch_size),
            rng,
            steps: 0,
            config: config.clone(),
            description,
            obs_dim: o_in,
        })
    }

    /// GEMM flops of one [`RewardSource::learn`] step and one [`RewardSource::relabel`] of
    /// `relabel_batch` transitions: the cross-entropy pass on 2n columns (forward, weight and
    /// input gradients), the penalty's pass on n (forward, input gradient, its tangent and weight
    /// gradient), the relabelling forward.
    pub fn step_flops(&self, relabel_batch: usize) -> f64 {
        let layers: Vec<f64> = self.net.layers.iter().map(|l| (l.fan_in() * l.fan_out()) as f64).collect();
        let (all, first, last) = (layers.iter().sum::<f64>(), layers[0], layers[layers.len() - 1]);
        let n = self.config.batch_size as f64;
        let cross_entropy = 2.0 * (2.0 * n) * (3.0 * all - first);
        let penalty = 2.0 * n * (4.0 * all - last);
        cross_entropy + penalty + 2.0 * relabel_batch as f64 * all
    }

    /// D(s, a) of the columns of `x` (`(obs + act) × n`).
    pub fn logits(&mut self, x: &DMatrix<f32>) -> DMatrix<f32> {
        self.net.forward(x, &mut self.tape).clone()
    }

    /// One step on a batch of demonstrations and one of replay transitions; returns
    /// (cross-entropy, gradient penalty, mean ‖∇D‖, mean D on D_E, mean D on replay, accuracy).
    ///
    /// The cross-entropy pass (on 2n columns) and the penalty's pass (on n interpolates) are
    /// independent until their gradients are summed, so they run one per core, each serially:
    /// the result does not depend on the thread count.
    fn step(&mut self, replay: &ReplayBuffer) -> Result<[f64; 6], NnError> {
        let n = self.config.batch_size;
        let (o, width) = (self.obs_dim, self.expert.nrows());
        replay.sample_into(&mut self.rng, &mut self.replay_batch);
        let expert_cols: Vec<usize> = (0..n).map(|_| self.rng.gen_range(0..self.expert.ncols())).collect();
        let eps: Vec<f32> = (0..n).map(|_| self.rng.gen()).collect();
        // [replay | expert] for the cross-entropy; ε x_replay + (1 − ε) x_E for the penalty.
        let x = self.net.input_mut(&mut self.tape, 2 * n);
        for (j, &e) in expert_cols.iter().enumerate() {
            let mut col = x.column_mut(j);
            col.rows_mut(0, o).copy_from(&self.replay_batch.obs.column(j));
            col.rows_mut(o, width - o).copy_from(&self.replay_batch.actions.column(j));
            x.column_mut(n + j).copy_from(&self.expert.column(e));
        }
        let x_hat = self.net.input_mut(&mut self.penalty_tape, n);
        let x = self.tape.input();
        for (j, &e) in eps.iter().enumerate() {
            for r in 0..width {
                x_hat[(r, j)] = e * x[(r, j)] + (1.0 - e) * x[(r, n + j)];
            }
        }

        let (net, weight) = (&self.net, self.config.gradient_penalty as f32);
        let (tape, grads) = (&mut self.tape, &mut self.grads);
        let (penalty_tape, penalty_grads) = (&mut self.penalty_tape, &mut self.penalty_grads);
        let cross_entropy_pass = || {
            serial(|| {
                let z = net.forward_tape(tape).clone();
                // softplus(z) = −log(1 − σ(z)) for replay (label 0), softplus(−z) = −log σ(z) for D_E.
                let softplus = |v: f64| v.max(0.0) + (-v.abs()).exp().ln_1p();
                let sigmoid = |v: f64| 1.0 / (1.0 + (-v).exp());
                let (mut loss, mut correct) = (0.0f64, 0usize);
                let d_z = net.output_grad_mut(tape);
                for j in 0..n {
                    let (zr, ze) = (z[j] as f64, z[n + j] as f64);
                    loss += (softplus(zr) + softplus(-ze)) / n as f64;
                    correct += usize::from(zr < 0.0) + usize::from(ze > 0.0);
                    d_z[j] = (sigmoid(zr) / n as f64) as f32;
                    d_z[n + j] = (-sigmoid(-ze) / n as f64) as f32;
                }
                net.backward_tape(tape, grads, GradMode::Overwrite, InputGrad::Skip);
                (z, loss, correct)
            })
        };
        let penalty_pass = || {
            serial(|| {
                net.forward_tape(penalty_tape);
                penalty_grads.fill_zero();
                net.input_gradient_penalty(penalty_tape, penalty_grads, weight)
            })
        };
        let ((z, loss, correct), penalty) = rayon::join(cross_entropy_pass, penalty_pass);
        let (penalty, grad_norm) = penalty?;
        for (g, p) in self.grads.tensors_mut().zip(self.penalty_grads.tensors()) {
            g.iter_mut().zip(p).for_each(|(g, p)| *g += p);
        }
        self.adam.step_mlp(&mut self.net, &self.grads)?;
        self.steps += 1;
        let mean = |r: std::ops::Range<usize>| r.clone().map(|j| z[j] as f64).sum::<f64>() / r.len() as f64;
        Ok([loss, penalty, grad_norm, mean(n..2 * n), mean(0..n), correct as f64 / (2 * n) as f64])
    }
}

impl RewardSource for Discriminator {
    fn describe(&self) -> String {
        self.description.clone()
    }

    fn reward(&mut self, obs: &[f64], action: &[f64], _next_obs: &[f64], _env_reward: f64) -> f64 {
        // A real state from the env gets the indicator 0; the absorbing state comes with its own.
        let indicator = (obs.len() < self.obs_dim).then_some(0.0);
        let state = obs.iter().copied().chain(indicator);
        let x = DMatrix::from_iterator(
            self.obs_dim + action.len(),
            1,
            state.chain(action.iter().copied()).map(|v| v as f32),
        );
        self.config.reward.of(self.net.forward(&x, &mut self.tape)[0]) as f64
    }

    fn takes_absorbing_indicator(&self) -> bool {
        self.config.absorbing_states
    }

    fn learn(&mut self, replay: &ReplayBuffer) -> Result<Option<serde_json::Value>, NnError> {
        let [cross_entropy, penalty, grad_norm, expert_logit, replay_logit, accuracy] = self.step(replay)?;
        Ok(Some(serde_json::json!({
            "cross_entropy": cross_entropy, "gradient_penalty": penalty, "grad_norm": grad_norm,
            "expert_logit": expert_logit, "replay_logit": replay_logit, "accuracy": accuracy,
        })))
    }

    fn relabel(&mut self, batch: &mut Batch) {
        let n = batch.len();
        let o = self.obs_dim;
        let x = self.net.input_mut(&mut self.tape, n);
        for j in 0..n {
            let mut col = x.column_mut(j);
            col.rows_mut(0, o).copy_from(&batch.obs.column(j));
            col.rows_mut(o, batch.actions.nrows()).copy_from(&batch.actions.column(j));
        }
        let logits = self.net.forward_tape(&mut self.tape);
        let form = self.config.reward;
        batch.rewards.iter_mut().zip(logits.iter()).for_each(|(r, &z)| *r = form.of(z));
    }

    fn checkpoint(&self) -> Option<(Vec<NamedTensor>, serde_json::Value)> {
        let state = DiscriminatorState { adam: self.adam.clone(), rng: self.rng.clone(), steps: self.steps };
        Some((self.net.named_tensors(), serde_json::to_value(state).expect("the state serialises")))
    }

    fn restore(&mut self, tensors: &[NamedTensor], state: &serde_json::Value) -> Result<(), String> {
        let state: DiscriminatorState =
            serde_json::from_value(state.clone()).map_err(|e| format!("the discriminator's state: {e}"))?;
        self.net.load_named_tensors(tensors).map_err(|e| format!("the discriminator's weights: {e}"))?;
        (self.adam, self.rng, self.steps) = (state.adam, state.rng, state.steps);
        Ok(())
    }
}

/// Trains SAC on `task` with a DAC discriminator learnt online against the demonstrations of
/// `data` as its reward; `out` is a SAC run folder ([`sac::train`]: logs, evaluations of the true
/// return, policies, checkpoints) with the discriminator's statistics in `log.jsonl`
/// (`reward_stats`) and its configuration in `dac.json` (also part of the reward's description
/// in `config.json`, so a resume with another discriminator is refused). With a
/// [`SacConfig::demonstration_share`], the agent's batches mix in the expert transitions of
/// `data` ([`sac::train_with_demonstrations`]).
pub fn train(
    data: &Dataset,
    task: Task,
    sac_config: &SacConfig,
    config: &DacConfig,
    out: &Path,
    options: &TrainOptions,
    progress: &mut dyn FnMut(&Progress),
) -> Result<SacSummary, SacError> {
    let mut discriminator = Discriminator::new(data, task, config).map_err(SacError::Config)?;
    // The agent's critics take the absorbing indicator exactly when the discriminator does.
    let sac_config = &SacConfig { absorbing_states: config.absorbing_states, ..sac_config.clone() };
    if !options.resume {
        // dac.json lets a resume find the configuration; written under the folder's lock, and
        // never over a run that exists (sac::train refuses that start just below).
        let _lock = store::OutputLock::acquire(out)?;
        if !store::holds_run(out)? {
            store::write_json(&out.join("dac.json"), config)?;
        }
    }
    // With a demonstration_share, the agent's batches mix in the same demonstrations (their rows
    // relabelled by the discriminator as every other row is); without, they are not read.
    let demonstrations = sac::Demonstrations { data, name: "given to DAC" };
    sac::train_with_demonstrations(task, sac_config, &mut discriminator, Some(demonstrations), out, options, progress)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_configurations_name_the_field() {
        let err = DacConfig { lr: 0.0, ..Default::default() }.validate().unwrap_err();
        assert!(err.contains("lr"), "{err}");
        let err = DacConfig { hidden: vec![], ..Default::default() }.validate().unwrap_err();
        assert!(err.contains("hidden"), "{err}");
        let err = DacConfig { gradient_penalty: f64::NAN, ..Default::default() }.validate().unwrap_err();
        assert!(err.contains("gradient_penalty"), "{err}");
    }
}
