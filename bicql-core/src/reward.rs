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
//!
//! A saved learned reward is a [`RewardModel`]: networks with a JSON card ([`RewardCard`]:
//! sizes, task, its statistics on the data it was learned from, the learner's configuration)
//! and a [`RewardScaling`] applied when an agent is paid with it. The card's `form`
//! ([`RewardForm`]) says what the networks compute: an MLP r(s, a) (BiCQL-ML; every card written
//! before the field existed), an MLP of one state r(s) or r(s') (BiCQL-ML's `reward_inputs`), IQ-Learn's implicit r(s, a, s') = Q(s, a) − γ V^π(s'), or CSIL's
//! r(s, a) = (1/d_a)(log π(a|s) − log p(a)); each form's evaluation lives in [`forms`]. Every
//! reward learner of the crate writes this format, and every consumer (SAC, DAC's comparisons,
//! the audit, `bicql eval`, [`LowestReward`]) reads it through [`RewardModel`] alone, whatever the
//! form, so this module depends on no learner.

pub mod forms;

pub use forms::{BoundedMlp, RewardForm, RewardNets, SoftQReward, StateInput, StateMlp, StationaryPolicy};

use crate::dataset::Dataset;
use crate::nn::{strip_prefix, with_prefix, Activation, Mlp, MlpTape, NamedTensor, NnError, SquashedGaussian};
use crate::replay_buffer::{Batch, ReplayBuffer};
use crate::shaping::{PotentialShaping, ShapingCard};
use crate::stats::mean_std;
use crate::store::{self, StoreError};
use crate::support::{Support, SupportCard, SupportFeatures};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The most action samples a soft-Q reward's V^π(s') may take ([`RewardForm::SoftQ`]'s `samples`; IQ-Learn
/// exports 10): each sample is a column of every reward evaluation, so a card asking for more is refused.
pub const MAX_SOFT_VALUE_SAMPLES: usize = 10_000;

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

    /// Whether [`RewardSource::reward`] and [`RewardSource::relabel`] take states with the
    /// absorbing-state indicator of [`crate::sac::SacConfig::absorbing_states`] (one more entry;
    /// the absorbing state itself is zeros and 1). Only DAC's discriminator with absorbing states
    /// does; SAC refuses the wrapper with any other reward.
    fn takes_absorbing_indicator(&self) -> bool {
        false
    }

    /// Called when an episode starts (before its first [`RewardSource::reward`]): a reward that
    /// depends on what happened earlier in the episode (the occupancy gate of
    /// [`crate::support`]) starts afresh. Most rewards keep the default, which does nothing.
    fn episode_start(&mut self) {}

    /// Potential-based shaping F = γ Φ(s') − Φ(s) ([`crate::shaping`]) that an agent of
    /// discount `discount` is paid on top of [`RewardSource::reward`] while it trains, with
    /// Φ(s') = 0 when the step `terminated`. It changes no policy's rank, so the audit and the
    /// evaluations leave it out. 0 for a reward without shaping (the default).
    fn shaping(&mut self, _obs: &[f64], _next_obs: &[f64], _terminated: bool, _discount: f64) -> f64 {
        0.0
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
/// use bicql_core::reward::{RewardModel, RewardScaling};
/// use bicql_core::reward::{LowestReward, RewardSource};
/// let load = |p: &str| RewardModel::load(std::path::Path::new(p)).map(|m| m.scaled(RewardScaling::NonNegative));
/// let mut reward = LowestReward::new(vec![load("runs/a/irl/reward")?, load("runs/b/irl/reward")?]).unwrap();
/// let r = reward.reward(&[0.0; 11], &[0.0; 3], &[0.0; 11], 0.0);
/// # Ok::<(), bicql_core::reward::RewardError>(())
/// ```
#[derive(Clone)]
pub struct LowestReward {
    models: Vec<RewardModel>,
}

impl LowestReward {
    /// At least one model, all of the same input sizes; `None` otherwise.
    pub fn new(models: Vec<RewardModel>) -> Option<LowestReward> {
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

    fn episode_start(&mut self) {
        self.models.iter_mut().for_each(|m| m.episode_start());
    }

    /// The mean of the models' shaping terms (a model without shaping counts as Φ = 0, so mixing
    /// shaped and unshaped models scales β down): a mean of potentials is a potential, so the
    /// invariance of [`crate::shaping`] holds for it too.
    fn shaping(&mut self, obs: &[f64], next_obs: &[f64], terminated: bool, discount: f64) -> f64 {
        let n = self.models.len() as f64;
        self.models.iter_mut().map(|m| m.shaping(obs, next_obs, terminated, discount)).sum::<f64>() / n
    }

    fn checkpoint(&self) -> Option<(Vec<NamedTensor>, serde_json::Value)> {
        let parts: Vec<_> = self.models.iter().map(|m| m.checkpoint()).collect();
        parts.iter().any(Option::is_some).then(|| {
            let mut tensors = Vec::new();
            for (k, part) in parts.iter().enumerate() {
                if let Some((t, _)) = part {
                    tensors.extend(with_prefix(&format!("model{k}"), t.clone()));
                }
            }
            (tensors, serde_json::json!({"models": parts.iter().map(|p| p.as_ref().map(|p| p.1.clone())).collect::<Vec<_>>()}))
        })
    }

    fn restore(&mut self, tensors: &[NamedTensor], state: &serde_json::Value) -> Result<(), String> {
        for (k, model) in self.models.iter_mut().enumerate() {
            let saved = &state["models"][k];
            if !saved.is_null() {
                model.restore(&strip_prefix(&format!("model{k}"), tensors), saved)?;
            }
        }
        Ok(())
    }
}

/// The `reward.json` of a saved reward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardCard {
    /// `"bicql_reward_mlp"`, `"bicql_reward_state_mlp"`, `"bicql_reward_soft_q"`, …: the
    /// [`RewardForm::kind`] of `form` (so a program that knows only the MLP refuses the others).
    pub kind: String,
    /// The task's short name (`hopper`), when the learner knew it.
    pub task: Option<String>,
    /// Observation size: the first `obs_dim` inputs.
    pub obs_dim: usize,
    /// Action size: the last `act_dim` inputs.
    pub act_dim: usize,
    /// Layer widths, input `[s; a]` first, output 1 (of the MLP, or of the critic Q for
    /// [`RewardForm::SoftQ`]); input `obs_dim` for [`RewardForm::StateMlp`]; for
    /// [`RewardForm::PolicyRatio`] `[obs_dim, K, 2 act_dim]`.
    pub sizes: Vec<usize>,
    /// What the networks compute and the form's constants; absent (the MLP) in older cards.
    #[serde(default, skip_serializing_if = "is_mlp")]
    pub form: RewardForm,
    /// Activation of the hidden layers (ReLU); the output layer is linear.
    pub hidden_activation: Activation,
    /// Mean, std and minimum of r_θ over the dataset it was learned from: what
    /// [`RewardScaling`] shifts and divides by.
    pub mean_on_data: f64,
    /// Population std of r_θ over the data (1 where it came out 0).
    pub std_on_data: f64,
    /// The lowest r_θ over the data: the zero of [`RewardScaling::NonNegative`].
    pub min_on_data: f64,
    /// The learner's configuration (JSON), for provenance.
    pub config: serde_json::Value,
    /// The support gate of the demonstrations ([`crate::support`]), when the reward has one; its
    /// points are in `support.safetensors` beside this card.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support: Option<SupportCard>,
    /// The potential-based shaping an agent is paid on top of the reward ([`crate::shaping`]),
    /// when the reward has one; its support's points are in `shaping.safetensors`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shaping: Option<ShapingCard>,
}

fn is_mlp(form: &RewardForm) -> bool {
    *form == RewardForm::Mlp
}

/// How a learned reward is scaled before an agent is trained on it, with r_θ's statistics on the
/// data it was learned from (an IRL reward is defined only up to such changes, but they are not
/// harmless where episodes can end early).
///
/// When a task terminates (Hopper and Walker2d fall, Ant flips), the end of an episode is worth 0
/// to the agent. Centred on the data's mean, half of the expert's own steps pay less than that,
/// so falling over becomes a way to stop losing reward. [`RewardScaling::NonNegative`] puts the
/// zero at the lowest reward the data holds instead: every step the data covers is worth at least
/// as much as ending the episode. This is the absorbing-state convention (DAC) with the absorbing
/// state paid the worst reward seen; on tasks that never terminate it changes nothing but a
/// constant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardScaling {
    /// r_θ as learned.
    Raw,
    /// (r_θ − mean) / std: mean 0 and std 1 on the data.
    Standardised,
    /// (r_θ − min) / std: 0 at the data's lowest reward, std 1 on the data.
    #[default]
    NonNegative,
}

impl RewardScaling {
    /// Every scaling, by its command-line name.
    pub const ALL: [RewardScaling; 3] = [RewardScaling::Raw, RewardScaling::Standardised, RewardScaling::NonNegative];

    /// The command-line name: `raw`, `standardised` or `non-negative`.
    pub fn name(self) -> &'static str {
        match self {
            RewardScaling::Raw => "raw",
            RewardScaling::Standardised => "standardised",
            RewardScaling::NonNegative => "non-negative",
        }
    }
}

impl std::fmt::Display for RewardScaling {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for RewardScaling {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        RewardScaling::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown reward scaling {s:?}; expected one of raw, standardised, non-negative"))
    }
}

/// A learned reward r_θ(s, a, s') of any [`RewardForm`], loadable by other programs and usable
/// as SAC's reward.
///
/// ```no_run
/// use bicql_core::reward::RewardModel;
/// use nalgebra::DMatrix;
/// let mut model = RewardModel::load(std::path::Path::new("runs/hopper/reward"))?;
/// let state_actions = DMatrix::<f32>::zeros(model.card.obs_dim + model.card.act_dim, 8);
/// let next_obs = DMatrix::<f32>::zeros(model.card.obs_dim, 8);
/// let r = model.evaluate_transitions(&state_actions, &next_obs); // 1 × 8
/// # Ok::<(), bicql_core::reward::RewardError>(())
/// ```
#[derive(Debug, Clone)]
pub struct RewardModel {
    /// The networks, of the card's form: for the MLP, `[s; a]` (`obs_dim + act_dim` inputs) →
    /// one raw reward, linear output.
    pub nets: RewardNets,
    /// The reward's description, saved beside the weights as `reward.json`.
    pub card: RewardCard,
    /// How [`RewardSource::reward`] scales r_θ (raw by default; see [`RewardModel::scaled`]).
    pub scaling: RewardScaling,
    /// When set, [`RewardSource::reward`] multiplies the scaled reward by the support gate
    /// g(d) ∈ (0, 1] (meant for [`RewardScaling::NonNegative`], where 0 is the value of ending an
    /// episode).
    pub support: Option<Support>,
    /// When set, the shaping toward the demonstrations' states that [`RewardSource::shaping`]
    /// pays an agent while it trains ([`crate::shaping`]).
    pub shaping: Option<PotentialShaping>,
    /// The occupancy gate's state in the current episode: each point's remaining capacity
    /// (empty until the first step of an episode), and scratch.
    occupancy: Vec<f32>,
    occupancy_scratch: Vec<(f64, usize)>,
    tape: MlpTape,
}

/// Why a saved reward cannot be loaded.
#[derive(Debug, Error)]
pub enum RewardError {
    /// `reward.json`, `reward.safetensors` or `support.safetensors` is missing or unreadable.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The path does not exist, the card contradicts itself or the task (kind, sizes,
    /// non-finite statistics or a non-positive std, a support of other features), or the
    /// weights or support points do not fit the card.
    #[error("{path}: {message}")]
    Invalid {
        /// The path given, or the file at fault.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl RewardModel {
    /// A reward net with its card, its statistics measured on `data` (the set it was learned
    /// from): what [`RewardScaling`] shifts and divides by. `config` is the learner's
    /// configuration as JSON, kept for provenance.
    pub fn fitted(net: Mlp, task: Option<&str>, config: serde_json::Value, data: &Dataset) -> RewardModel {
        RewardModel::fitted_nets(RewardNets::Mlp(net), task, config, data)
    }

    /// [`RewardModel::fitted`] for networks of any form.
    pub fn fitted_nets(nets: RewardNets, task: Option<&str>, config: serde_json::Value, data: &Dataset) -> RewardModel {
        let (sizes, form) = match &nets {
            RewardNets::Mlp(net) => (net.sizes(), RewardForm::Mlp),
            RewardNets::BoundedMlp(b) => (b.net.sizes(), RewardForm::BoundedMlp { bound: b.bound as f64 }),
            RewardNets::StateMlp(r) => (r.net.sizes(), RewardForm::StateMlp { of: r.of }),
            RewardNets::SoftQ(q) => (
                q.critic.sizes(),
                RewardForm::SoftQ {
                    gamma: q.gamma,
                    alpha: q.alpha,
                    samples: q.noise.ncols(),
                    noise_seed: q.noise_seed,
                    actor_sizes: q.actor.sizes(),
                    log_std_min: q.head.log_std_min,
                    log_std_max: q.head.log_std_max,
                },
            ),
            RewardNets::PolicyRatio(p) => (
                vec![p.obs_dim(), p.centres.ncols(), 2 * p.act_dim()],
                RewardForm::PolicyRatio {
                    centres: p.centres.ncols(),
                    lengthscale: p.lengthscale,
                    prior_std: p.prior_std,
                    log_std_range: p.log_std_range,
                },
            ),
        };
        let mut model = RewardModel {
            card: RewardCard {
                kind: form.kind().into(),
                task: task.map(String::from),
                obs_dim: data.obs_dim,
                act_dim: data.act_dim,
                sizes,
                form,
                hidden_activation: Activation::Relu,
                mean_on_data: 0.0,
                std_on_data: 1.0,
                min_on_data: 0.0,
                config,
                support: None,
                shaping: None,
            },
            nets,
            support: None,
            shaping: None,
            occupancy: Vec::new(),
            occupancy_scratch: Vec::new(),
            scaling: RewardScaling::Raw,
            tape: MlpTape::default(),
        };
        let rows: Vec<usize> = (0..data.len()).collect();
        let mut all = Vec::with_capacity(data.len());
        for chunk in rows.chunks(4096) {
            let next = DMatrix::from_fn(data.obs_dim, chunk.len(), |r, c| data.next_obs(chunk[c])[r]);
            all.extend(model.evaluate_transitions(&data.state_actions(chunk), &next).iter().map(|&x| x as f64));
        }
        let (mean, std) = mean_std(&all);
        model.card.mean_on_data = mean;
        model.card.std_on_data = if std > 0.0 { std } else { 1.0 };
        model.card.min_on_data = all.iter().copied().fold(f64::INFINITY, f64::min);
        model
    }

    /// r_θ for each column of `state_actions` (`(obs_dim + act_dim) × n`), raw, for a reward of
    /// (s, a) alone (every form but [`RewardForm::SoftQ`] and a [`RewardForm::StateMlp`] of s').
    ///
    /// # Panics
    /// For a reward that needs s' too: use [`RewardModel::evaluate_transitions`] (a programmer error).
    pub fn evaluate(&mut self, state_actions: &DMatrix<f32>) -> DMatrix<f32> {
        match &self.nets {
            RewardNets::SoftQ(_) => {
                panic!("RewardModel::evaluate: an IQ-Learn reward needs s'; use evaluate_transitions")
            }
            RewardNets::StateMlp(r) if r.of == StateInput::NextState => {
                panic!("RewardModel::evaluate: a reward of s' needs s'; use evaluate_transitions")
            }
            _ => {
                let next = DMatrix::zeros(0, state_actions.ncols());
                self.evaluate_transitions(state_actions, &next)
            }
        }
    }

    /// r_θ for each transition, raw: column j of `state_actions` is `[s; a]`, of `next_obs` s'
    /// (ignored, and may have 0 rows, for a reward of (s, a) or s alone).
    pub fn evaluate_transitions(&mut self, state_actions: &DMatrix<f32>, next_obs: &DMatrix<f32>) -> DMatrix<f32> {
        match &self.nets {
            RewardNets::Mlp(net) => net.forward(state_actions, &mut self.tape).clone(),
            RewardNets::BoundedMlp(b) => b.evaluate(state_actions, &mut self.tape),
            RewardNets::StateMlp(r) => r.evaluate(state_actions, next_obs, &mut self.tape),
            RewardNets::SoftQ(q) => {
                DMatrix::from_row_slice(1, state_actions.ncols(), &q.evaluate(state_actions, next_obs))
            }
            RewardNets::PolicyRatio(p) => DMatrix::from_row_slice(1, state_actions.ncols(), &p.evaluate(state_actions)),
        }
    }

    /// Every parameter tensor of the reward's networks, under the names of `reward.safetensors`.
    pub fn named_tensors(&self) -> Vec<NamedTensor> {
        match &self.nets {
            RewardNets::Mlp(net) => with_prefix("reward", net.named_tensors()),
            RewardNets::BoundedMlp(b) => with_prefix("reward", b.net.named_tensors()),
            RewardNets::StateMlp(r) => with_prefix("reward", r.net.named_tensors()),
            RewardNets::SoftQ(q) => {
                let mut out = with_prefix("critic", q.critic.named_tensors());
                out.extend(with_prefix("actor", q.actor.named_tensors()));
                out
            }
            RewardNets::PolicyRatio(p) => with_prefix("policy", p.named_tensors()),
        }
    }

    /// The same model, gated by `support` (or ungated with `None`).
    pub fn with_support(mut self, support: Option<Support>) -> RewardModel {
        self.card.support = support.as_ref().map(|s| s.to_parts().0);
        self.support = support;
        self.occupancy.clear();
        self
    }

    /// The same model with `shaping` (or none).
    pub fn with_shaping(mut self, shaping: Option<PotentialShaping>) -> RewardModel {
        self.card.shaping = shaping.as_ref().map(|s| s.to_parts().0);
        self.shaping = shaping;
        self
    }

    /// The shaping of potential scale `scale` on the states of the expert transitions of `data`,
    /// its width `width_scale` × their median neighbour distance ([`crate::support`]); `None` with
    /// fewer than two expert transitions. The error says what is out of range.
    pub fn demonstration_shaping(
        data: &Dataset,
        scale: f64,
        width_scale: f64,
    ) -> Result<Option<PotentialShaping>, String> {
        if !(width_scale.is_finite() && width_scale > 0.0) {
            return Err(format!("the shaping's width is {width_scale}; it must be a positive number"));
        }
        match RewardModel::demonstration_support(data, SupportFeatures::States, width_scale, None) {
            None => Ok(None),
            Some(support) => PotentialShaping::new(scale, support).map(Some),
        }
    }

    /// The shaping Φ = β · (V̂_φ(s) − r_min/(1 − γ)) / σ_r with the BiCQL-ML critic φ saved at
    /// `critic` (a run's `irl/q/q.safetensors`, learned with this reward), V̂ over `samples` fixed
    /// uniform actions ([`crate::shaping::CriticValue`]); γ, τ and the critic's widths come from the
    /// card's learner configuration, r_min and σ_r from its statistics on the data.
    pub fn critic_shaping(&self, critic: &Path, scale: f64, samples: usize) -> Result<PotentialShaping, RewardError> {
        let invalid = |message: String| RewardError::Invalid { path: critic.to_path_buf(), message };
        let config = &self.card.config;
        let (gamma, temperature) = (config["gamma"].as_f64(), config["temperature"].as_f64());
        let hidden: Option<Vec<usize>> =
            config["hidden"].as_array().map(|h| h.iter().filter_map(|w| w.as_u64().map(|w| w as usize)).collect());
        let (Some(gamma), Some(temperature), Some(hidden)) = (gamma, temperature, hidden) else {
            return Err(invalid(
                "the reward's card has no BiCQL-ML configuration (gamma, temperature, hidden): a critic potential \
                 needs the critic learned with a BiCQL-ML reward"
                    .into(),
            ));
        };
        if !(0.0..1.0).contains(&gamma) {
            return Err(invalid(format!("the reward's card has gamma {gamma}; the potential needs one in [0, 1)")));
        }
        let (o, a) = (self.card.obs_dim, self.card.act_dim);
        let sizes: Vec<usize> = std::iter::once(o + a).chain(hidden).chain([1]).collect();
        let card = crate::shaping::CriticCard {
            sizes,
            samples,
            seed: 0,
            temperature,
            offset: self.card.min_on_data / (1.0 - gamma),
            unit: self.card.std_on_data,
        };
        let (tensors, _) = store::load_finite_tensors(critic)?;
        let value =
            crate::shaping::CriticValue::from_tensors(&strip_prefix("q", &tensors), card, a).map_err(invalid)?;
        PotentialShaping::from_critic(scale, value).map_err(invalid)
    }

    /// The support of the expert transitions of `data` (each expert episode a range), with the
    /// features and width scale given; `None` with fewer than two expert transitions.
    /// With `episode_steps`, the occupancy gate for episodes of that many steps.
    pub fn demonstration_support(
        data: &Dataset,
        features: SupportFeatures,
        width_scale: f64,
        episode_steps: Option<usize>,
    ) -> Option<Support> {
        let mut points = Vec::new();
        let mut episodes = Vec::new();
        for range in data.episodes() {
            let rows: Vec<usize> = range.filter(|&i| data.is_expert[i]).collect();
            if rows.is_empty() {
                continue;
            }
            let start = points.len();
            for &i in &rows {
                points.push(match features {
                    SupportFeatures::States => data.obs(i).to_vec(),
                    SupportFeatures::StateActions => data.obs(i).iter().chain(data.action(i)).copied().collect(),
                });
            }
            episodes.push(start..points.len());
        }
        Support::fit_with(&points, &episodes, features, width_scale, episode_steps)
    }

    /// The same model, scaled as `scaling` says when used as a reward.
    pub fn scaled(mut self, scaling: RewardScaling) -> RewardModel {
        self.scaling = scaling;
        self
    }

    /// `raw` (a value of [`RewardModel::evaluate`]) scaled as [`RewardModel::scaling`] says.
    pub fn scale(&self, raw: f64) -> f64 {
        match self.scaling {
            RewardScaling::Raw => raw,
            RewardScaling::Standardised => (raw - self.card.mean_on_data) / self.card.std_on_data,
            RewardScaling::NonNegative => (raw - self.card.min_on_data) / self.card.std_on_data,
        }
    }

    /// Writes `DIR/reward.safetensors` and `DIR/reward.json`.
    pub fn save(&self, dir: &Path) -> Result<(), StoreError> {
        let meta = BTreeMap::from([("format".to_string(), "bicql reward".to_string())]);
        store::save_tensors(&dir.join("reward.safetensors"), &self.named_tensors(), &meta)?;
        if let Some(support) = &self.support {
            let meta = BTreeMap::from([("format".to_string(), "bicql support".to_string())]);
            store::save_tensors(&dir.join("support.safetensors"), &[support.to_parts().1], &meta)?;
        }
        if let Some(shaping) = &self.shaping {
            let meta = BTreeMap::from([("format".to_string(), "bicql shaping".to_string())]);
            store::save_tensors(&dir.join("shaping.safetensors"), &shaping.to_parts().1, &meta)?;
        }
        store::write_json(&dir.join("reward.json"), &self.card)
    }

    /// Writes the reward as a new folder `dir`, whole or not at all: the files go to a temporary
    /// folder beside it, which is then renamed to `dir`. An existing `dir` that is not empty — the
    /// reward this one was made from, another reward, anything — is refused, so nothing is
    /// overwritten; a kill leaves at most a hidden `.NAME.tmp-PID` folder beside it.
    ///
    /// For commands that derive a reward from another (`bicql gate`, `bicql shape`); a learner
    /// writes into its own run folder with [`RewardModel::save`].
    pub fn save_new(&self, dir: &Path) -> Result<(), StoreError> {
        store::ensure_new_folder(dir)?;
        let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|source| StoreError::Io {
            action: "create the folder",
            path: parent.to_path_buf(),
            source,
        })?;
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let staging = parent.join(format!(".{name}.tmp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&staging);
        let result = self.save(&staging).and_then(|()| {
            // rename(2) replaces an empty folder and refuses a non-empty one, so a folder made
            // meanwhile by someone else is not lost either.
            std::fs::rename(&staging, dir).map_err(|source| StoreError::Io {
                action: "rename the new reward folder onto",
                path: dir.to_path_buf(),
                source,
            })
        });
        if result.is_err() {
            let _ = std::fs::remove_dir_all(&staging);
        }
        result
    }

    /// [`RewardModel::load`], refusing a reward whose input sizes are not `task`'s.
    /// The task its card names (when it names one) must be `task` too: HalfCheetah and Walker2d have
    /// the same sizes.
    pub fn load_for(path: &Path, task: bicql_envs::Task) -> Result<RewardModel, RewardError> {
        let model = RewardModel::load(path)?;
        let (o, a) = (task.observation_dim(), task.action_dim());
        if (model.card.obs_dim, model.card.act_dim) != (o, a) {
            return Err(RewardError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "the reward takes {} + {} inputs, {} has {o} + {a}",
                    model.card.obs_dim,
                    model.card.act_dim,
                    task.gym_id()
                ),
            });
        }
        if let Some(name) = &model.card.task {
            let card = if path.is_dir() { path.join("reward.json") } else { path.with_file_name("reward.json") };
            task.check_named(name).map_err(|why| RewardError::Invalid {
                path: card,
                message: format!("the task the reward was learned on (its `task`) {why}"),
            })?;
        }
        Ok(model)
    }

    /// Loads a reward folder (or the path of one of its two files).
    pub fn load(path: &Path) -> Result<RewardModel, RewardError> {
        if !path.exists() {
            return Err(RewardError::Invalid {
                path: path.to_path_buf(),
                message: "no such folder (a reward folder holds reward.json and reward.safetensors)".into(),
            });
        }
        let dir =
            if path.is_dir() { path.to_path_buf() } else { path.parent().unwrap_or(Path::new(".")).to_path_buf() };
        let card_path = dir.join("reward.json");
        let card: RewardCard = store::read_json(&card_path)?;
        let invalid = |message: String| RewardError::Invalid { path: card_path.clone(), message };
        if card.kind != card.form.kind() {
            return Err(invalid(format!(
                "field `kind` is {:?}, but field `form` says {:?} (expected \"{}\")",
                card.kind,
                card.form,
                card.form.kind()
            )));
        }
        let (o, a) = (card.obs_dim, card.act_dim);
        let weights = dir.join("reward.safetensors");
        let (tensors, _) = store::load_finite_tensors(&weights)?;
        let bad_weights = |message: String| RewardError::Invalid { path: weights.clone(), message };
        // The card's sizes are checked against the file's tensors before any network is made.
        let mlp = |sizes: &[usize], prefix: &str| -> Result<Mlp, RewardError> {
            Mlp::from_named_tensors(
                sizes,
                card.hidden_activation,
                Activation::Identity,
                &strip_prefix(prefix, &tensors),
            )
            .map_err(|e| bad_weights(e.to_string()))
        };
        let critic_sizes_fit = card.sizes.first() == Some(&(o + a)) && card.sizes.last() == Some(&1);
        let nets = match &card.form {
            RewardForm::Mlp => {
                if !critic_sizes_fit {
                    return Err(invalid(format!("field `sizes` {:?} does not fit obs_dim + act_dim → 1", card.sizes)));
                }
                RewardNets::Mlp(mlp(&card.sizes, "reward")?)
            }
            RewardForm::BoundedMlp { bound } => {
                if !critic_sizes_fit {
                    return Err(invalid(format!("field `sizes` {:?} does not fit obs_dim + act_dim → 1", card.sizes)));
                }
                if !(bound.is_finite() && *bound > 0.0) {
                    return Err(invalid(format!("field `form.bound` is {bound}; it must be a positive number")));
                }
                RewardNets::BoundedMlp(BoundedMlp { net: mlp(&card.sizes, "reward")?, bound: *bound as f32 })
            }
            RewardForm::StateMlp { of } => {
                if card.sizes.first() != Some(&o) || card.sizes.last() != Some(&1) {
                    return Err(invalid(format!("field `sizes` {:?} does not fit obs_dim → 1", card.sizes)));
                }
                RewardNets::StateMlp(StateMlp { net: mlp(&card.sizes, "reward")?, of: *of })
            }
            RewardForm::SoftQ { gamma, alpha, samples, noise_seed, actor_sizes, log_std_min, log_std_max } => {
                if !critic_sizes_fit {
                    return Err(invalid(format!(
                        "field `sizes` {:?} (the critic's) does not fit obs_dim + act_dim → 1",
                        card.sizes
                    )));
                }
                if actor_sizes.first() != Some(&o) || actor_sizes.last() != Some(&(2 * a)) {
                    return Err(invalid(format!(
                        "field `form.actor_sizes` {actor_sizes:?} does not fit obs_dim → 2 act_dim"
                    )));
                }
                let in_range = *gamma > 0.0
                    && *gamma < 1.0
                    && alpha.is_finite()
                    && *alpha >= 0.0
                    && (1..=MAX_SOFT_VALUE_SAMPLES).contains(samples)
                    && log_std_min < log_std_max;
                if !in_range {
                    return Err(invalid(format!(
                        "fields `form.gamma` {gamma} (in (0, 1)), `form.alpha` {alpha} (≥ 0), `form.samples` \
                         {samples} (1 to {MAX_SOFT_VALUE_SAMPLES}) or the log-std range {log_std_min}..{log_std_max} are out of range"
                    )));
                }
                let head = SquashedGaussian { action_dim: a, log_std_min: *log_std_min, log_std_max: *log_std_max };
                RewardNets::SoftQ(SoftQReward::new(
                    mlp(&card.sizes, "critic")?,
                    mlp(actor_sizes, "actor")?,
                    head,
                    *gamma,
                    *alpha,
                    *samples,
                    *noise_seed,
                ))
            }
            RewardForm::PolicyRatio { centres, lengthscale, prior_std, log_std_range } => {
                let positive = |x: f32| x.is_finite() && x > 0.0;
                if !(positive(*lengthscale) && positive(*prior_std) && positive(*log_std_range)) || *centres == 0 {
                    return Err(invalid(format!(
                        "fields `form.centres` {centres}, `form.lengthscale` {lengthscale}, `form.prior_std` \
                         {prior_std} and `form.log_std_range` {log_std_range} must be positive"
                    )));
                }
                if card.sizes != [o, *centres, 2 * a] {
                    return Err(invalid(format!(
                        "field `sizes` {:?} does not fit [obs_dim, form.centres, 2 act_dim]",
                        card.sizes
                    )));
                }
                let policy = StationaryPolicy::from_tensors(
                    &strip_prefix("policy", &tensors),
                    o,
                    a,
                    *centres,
                    *lengthscale,
                    *prior_std,
                    *log_std_range,
                )
                .map_err(bad_weights)?;
                RewardNets::PolicyRatio(policy)
            }
        };
        let usable = card.std_on_data > 0.0
            && card.std_on_data.is_finite()
            && card.mean_on_data.is_finite()
            && card.min_on_data.is_finite();
        if !usable {
            return Err(invalid(format!(
                "fields `mean_on_data`, `std_on_data`, `min_on_data` must be finite and the std positive (got {}, {}, {})",
                card.mean_on_data, card.std_on_data, card.min_on_data
            )));
        }
        let support = match &card.support {
            None => None,
            Some(support_card) => {
                let path = dir.join("support.safetensors");
                let (tensors, _) = store::load_finite_tensors(&path)?;
                let support = Support::from_parts(support_card, &tensors)
                    .map_err(|message| RewardError::Invalid { path: path.clone(), message })?;
                let expected = match support.features {
                    SupportFeatures::States => card.obs_dim,
                    SupportFeatures::StateActions => card.obs_dim + card.act_dim,
                };
                if support.dim != expected {
                    return Err(invalid(format!(
                        "field `support` has {} features, the reward's {:?} are {expected}",
                        support.dim, support.features
                    )));
                }
                Some(support)
            }
        };
        let shaping = match &card.shaping {
            None => None,
            Some(shaping_card) => {
                let path = dir.join("shaping.safetensors");
                let (tensors, _) = store::load_finite_tensors(&path)?;
                let shaping = PotentialShaping::from_parts(shaping_card, &tensors, card.act_dim)
                    .map_err(|message| RewardError::Invalid { path: path.clone(), message })?;
                if shaping.obs_dim() != card.obs_dim {
                    return Err(invalid(format!(
                        "field `shaping` has {} state features, the reward's states {}",
                        shaping.obs_dim(),
                        card.obs_dim
                    )));
                }
                Some(shaping)
            }
        };
        Ok(RewardModel {
            nets,
            card,
            scaling: RewardScaling::Raw,
            support,
            shaping,
            occupancy: Vec::new(),
            occupancy_scratch: Vec::new(),
            tape: MlpTape::default(),
        })
    }
}

impl RewardSource for RewardModel {
    fn describe(&self) -> String {
        // A fingerprint of the weights, so that a resumed SAC run notices another reward folder.
        // (The MLP's is over its parameters in `Mlp::params` order, as before the other forms.)
        let mut hash = 0xcbf2_9ce4_8422_2325u64;
        let mut add = |values: &[f32]| {
            for x in values {
                for byte in x.to_bits().to_le_bytes() {
                    hash = (hash ^ byte as u64).wrapping_mul(0x0100_0000_01b3);
                }
            }
        };
        let name = match &self.nets {
            RewardNets::Mlp(net) => {
                net.params().for_each(&mut add);
                "BiCQL-ML reward"
            }
            RewardNets::BoundedMlp(b) => {
                b.net.params().for_each(&mut add);
                add(&[b.bound]);
                "BiCQL-ML bounded reward"
            }
            RewardNets::StateMlp(r) => {
                r.net.params().for_each(&mut add);
                match r.of {
                    StateInput::State => "BiCQL-ML reward of the state",
                    StateInput::NextState => "BiCQL-ML reward of the next state",
                }
            }
            RewardNets::SoftQ(q) => {
                q.critic.params().chain(q.actor.params()).for_each(&mut add);
                add(q.noise.as_slice());
                "IQ-Learn implicit reward"
            }
            RewardNets::PolicyRatio(_) => {
                self.named_tensors().iter().for_each(|t| add(&t.data));
                "CSIL reward"
            }
        };
        format!(
            "{name} {hash:016x}{}{}",
            self.card.task.as_ref().map_or(String::new(), |t| format!(" of {t}")),
            match self.scaling {
                RewardScaling::Raw => "",
                RewardScaling::Standardised => " (standardised on its data)",
                RewardScaling::NonNegative => " (non-negative: zero at its minimum on the data, std 1)",
            }
        ) + &self.support.as_ref().map_or(String::new(), |s| {
            // The occupancy gate's slack (its mass against one episode's), named when it is not 1.
            let slack = s.capacity.map(|c| c * s.len() as f64 / crate::bicql::EPISODE_STEPS as f64);
            format!(
                ", gated by the {} of {} demonstration {:?} (width {:.3}{})",
                if s.capacity.is_some() { "occupancy" } else { "support" },
                s.len(),
                s.features,
                s.width,
                slack.filter(|x| (x - 1.0).abs() > 1e-9).map_or(String::new(), |x| format!(", slack {x:.3}"))
            )
        }) + &self.shaping.as_ref().map_or(String::new(), |s| format!(", {}", s.describe()))
    }

    fn reward(&mut self, obs: &[f64], action: &[f64], next_obs: &[f64], _env_reward: f64) -> f64 {
        let x = DMatrix::from_iterator(obs.len() + action.len(), 1, obs.iter().chain(action).map(|&v| v as f32));
        let next = match &self.nets {
            RewardNets::SoftQ(_) => DMatrix::from_iterator(next_obs.len(), 1, next_obs.iter().map(|&v| v as f32)),
            RewardNets::StateMlp(r) if r.of == StateInput::NextState => {
                DMatrix::from_iterator(next_obs.len(), 1, next_obs.iter().map(|&v| v as f32))
            }
            _ => DMatrix::zeros(0, 1),
        };
        let raw = crate::nn::serial(|| self.evaluate_transitions(&x, &next))[0] as f64;
        let r = self.scale(raw);
        match &self.support {
            None => r,
            Some(support) if support.capacity.is_some() => {
                if self.occupancy.len() != support.len() {
                    self.occupancy = support.fresh_capacity();
                }
                let x = support.features_of(obs, action);
                r * support.coupled_gate(&x, &mut self.occupancy, &mut self.occupancy_scratch)
            }
            Some(support) => r * support.gate(&support.features_of(obs, action)),
        }
    }

    fn shaping(&mut self, obs: &[f64], next_obs: &[f64], terminated: bool, discount: f64) -> f64 {
        self.shaping.as_mut().map_or(0.0, |s| s.shaping(obs, next_obs, terminated, discount))
    }

    fn episode_start(&mut self) {
        if let Some(support) = &self.support {
            if support.capacity.is_some() {
                self.occupancy = support.fresh_capacity();
            }
        }
    }

    /// The occupancy gate's state within the current episode (none for other rewards), so a
    /// run stopped mid-episode resumes paying exactly as it would have.
    fn checkpoint(&self) -> Option<(Vec<NamedTensor>, serde_json::Value)> {
        let support = self.support.as_ref().filter(|s| s.capacity.is_some())?;
        let remaining =
            if self.occupancy.len() == support.len() { self.occupancy.clone() } else { support.fresh_capacity() };
        Some((
            vec![NamedTensor { name: "occupancy".into(), shape: vec![remaining.len()], data: remaining }],
            serde_json::json!({"kind": "occupancy gate", "points": support.len()}),
        ))
    }

    fn restore(&mut self, tensors: &[NamedTensor], state: &serde_json::Value) -> Result<(), String> {
        let Some(support) = self.support.as_ref().filter(|s| s.capacity.is_some()) else {
            return Err("the checkpoint holds an occupancy gate's state, this reward has none".into());
        };
        let t = tensors.iter().find(|t| t.name == "occupancy").ok_or("no tensor `occupancy` in the checkpoint")?;
        if state["points"] != serde_json::json!(support.len()) || t.data.len() != support.len() {
            return Err(format!(
                "the occupancy state is for {} points, this reward's support has {}",
                state["points"],
                support.len()
            ));
        }
        self.occupancy = t.data.clone();
        Ok(())
    }
}
