//! BiCQL-ML: a reward from demonstrations by bi-level Conservative Q-Learning (the paper's
//! Algorithm 1, on continuous actions as `docs/algorithm.md` defines it).
//!
//! One file, top to bottom: the configuration, the learner and its two levels, the per-iteration
//! diagnostics, the training loop with checkpoints, and the saved reward ([`RewardModel`]).
//!
//! ```text
//! V̂_φ(s) = τ [ logsumexp_i (Q_φ(s, a_i)/τ − log q(a_i)) − log M ],  a_i ~ q = U([-1, 1]^d)
//!
//! lower level, K_Q steps on batches of D:
//!   y      = r_θ(s, a) + γ (1 − d) V̂_φ̄(s')                    (time-outs are not terminal)
//!   L(φ)   = ½ mean (Q_φ(s, a) − y)²  +  α mean (V̂_φ(s) − Q_φ(s, a))
//! upper level, K_R steps on batches of D_E (or D):
//!   t      = Q_φ(s, a) − γ (1 − d) V̂_φ(s')                    (no gradient into φ)
//!   L(θ)   = mean (r_θ(s, a) − t)²
//! ```
//! The target critic φ̄ is synchronised every `target_sync_every` Q steps (or Polyak-averaged).
//! With `adaptive_alpha`, α is tuned toward a target conservative gap, as Lagrangian CQL does.

use crate::dataset::Dataset;
use crate::nn::{
    soft_update, strip_prefix, threads::keep_workers_awake, with_prefix, Activation, Adam, AdamConfig, GradMode, Init,
    InputGrad, Mlp, MlpGrads, MlpTape, NamedTensor, NnError,
};
use crate::reward::{BoundedMlp, RewardModel, RewardNets, StateInput, StateMlp};
use crate::shaping::PotentialShaping;
use crate::soft_value::{self, Proposal};
use crate::stats::{mean_std, pearson, spearman};
use crate::store::{self, CheckpointKind, OpenError, RunFolder, Start, StoreError};
use crate::support::{Support, SupportFeatures};
use crate::tensorboard::EventLog;
use bicql_envs::Task;
use nalgebra::DMatrix;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

// ---------------------------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------------------------

/// How the target critic follows the critic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum TargetUpdate {
    /// Copy the critic every `every` Q steps (the paper).
    Periodic {
        /// Critic steps between copies (at least 1).
        every: usize,
    },
    /// φ̄ ← τ φ + (1 − τ) φ̄ after every Q step.
    Polyak {
        /// The critic's weight τ in each average, in (0, 1] (not the temperature τ).
        tau: f64,
    },
}

/// Which transitions the reward regresses on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardData {
    /// The demonstrations D_E (Algorithm 1).
    Expert,
    /// All of D (eq. 8).
    All,
}

/// What the upper level regresses r_θ(s, a) onto.
///
/// Both are functions of the current critic φ; they differ by a potential-based shaping term. With V̂(s) the soft
/// value, `Q(s, a) − γ (1 − d) V̂(s') = A(s, a) + V̂(s) − γ (1 − d) V̂(s')` where `A = Q − V̂` is the soft advantage:
/// the two rewards have the same optimal policies in an MDP without early termination (Ng et al., 1999), but the
/// advantage is greedy-aligned — at every state the action it pays most is the Boltzmann policy's mode, the
/// expert's where φ fits the data — so an agent need not discover the expert's long-horizon plan through a reward
/// that pays it only later (docs/reward-robustness.md, §1, item 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardTarget {
    /// The paper's inverse Bellman target `Q(s, a) − γ (1 − d) V̂(s')`.
    #[default]
    InverseBellman,
    /// The soft advantage `Q(s, a) − V̂(s)` (V̂ at the transition's own state, with the same proposal and M);
    /// with `reward_alternatives` the alternatives' targets `Q(s, ã) − V̂(s)` need no next state.
    SoftAdvantage,
}

impl RewardTarget {
    fn is_inverse_bellman(&self) -> bool {
        *self == RewardTarget::InverseBellman
    }
}

/// What r_θ reads: the paper's state-action pair, or one state of the transition alone.
///
/// The task's reward on the locomotion tasks is mostly a function of where the body goes (forward
/// velocity, which the observation holds, and staying up) with a small control cost; an r_θ(s, a)
/// regressed at the demonstrations' pairs leans on the action instead (its input gradient there is
/// mostly along a: docs/results.md, "Session 23"), so off the data it pays imitating the
/// expert's actions more than reaching the expert's states. A reward of one state cannot: it pays
/// an action only by where it leads. On the demonstrations the regression is the same (each
/// state has its one action there); off them the extrapolation is over states alone. The
/// state-only rewards of f-IRL (Ni et al., CoRL 2020), ML-IRL (Zeng et al., NeurIPS 2022) and
/// AIRL's disentangled g(s) (Fu et al., ICLR 2018) are of this kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardInputs {
    /// r_θ(s, a), the paper's.
    #[default]
    StateAction,
    /// r_θ(s): the state the transition starts from.
    State,
    /// r_θ(s'): the state the transition reaches.
    NextState,
}

impl RewardInputs {
    fn is_state_action(&self) -> bool {
        *self == RewardInputs::StateAction
    }

    /// The saved reward's state input, for a reward of one state (none: of `[s; a]`).
    ///
    /// ```
    /// use bicql_core::bicql::RewardInputs;
    /// use bicql_core::reward::StateInput;
    /// assert_eq!(RewardInputs::NextState.state_input(), Some(StateInput::NextState));
    /// assert_eq!(RewardInputs::StateAction.state_input(), None);
    /// ```
    pub fn state_input(self) -> Option<StateInput> {
        match self {
            RewardInputs::StateAction => None,
            RewardInputs::State => Some(StateInput::State),
            RewardInputs::NextState => Some(StateInput::NextState),
        }
    }

    /// The reward net's inputs for transitions whose `[s; a]` are `state_actions` (the state's
    /// `obs_dim` rows first) and whose s' are `next_obs`.
    fn of<'a>(
        self,
        obs_dim: usize,
        state_actions: &'a DMatrix<f32>,
        next_obs: &'a DMatrix<f32>,
    ) -> Cow<'a, DMatrix<f32>> {
        match self {
            RewardInputs::StateAction => Cow::Borrowed(state_actions),
            RewardInputs::State => Cow::Owned(state_actions.rows(0, obs_dim).into_owned()),
            RewardInputs::NextState => Cow::Borrowed(next_obs),
        }
    }
}

/// A contrast against offline negatives in the reward step (docs/reward-robustness.md, lever 2):
///
/// ```text
/// L(θ) = mean_D (r_θ − t)²  +  λ_c [ mean_N r_θ − mean_{D_E} r_θ ]  +  λ_2 mean_{D_E ∪ N} r_θ²
/// ```
///
/// The regression fits r_θ only where the data is; the contrast lowers it at negatives N the
/// learner makes without any environment step: each transition's state with uniform actions
/// (the actions CQL pushes Q down at, whose rewards the regression never sees) and the
/// transition's action at its state perturbed by N(0, σ²) in units of each observation
/// dimension's std on D (the states just off the demonstrations); and, with a mixed D (`bicql
/// dataset --kind mixed`), transitions of D's non-expert part as they are (`data_negatives`: the
/// random and medium episodes, which differ from the expert's where the task's progress is, e.g.
/// forward velocity, a feature expert-only data never varies). The L2 term keeps the scale:
/// without it the contrast is unbounded below at N; with free values it puts a negative at
/// `−λ_c (|D_E| + |N|) / (2 λ_2 |N|)` (tested). CLARE (ICLR 2023) and Offline ML-IRL (NeurIPS
/// 2023) fit their rewards with such a term; here without a learned model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contrast {
    /// λ_c, the weight of `mean_N r − mean_{D_E} r`.
    pub weight: f64,
    /// λ_2, the weight of `mean r²` over the batch and its negatives.
    pub l2: f64,
    /// Negatives per transition with a uniform action at its state.
    pub action_negatives: usize,
    /// Negatives per transition at its state perturbed, with its action.
    pub state_negatives: usize,
    /// σ of the state perturbation, in units of each observation dimension's std on D.
    pub state_noise: f64,
    /// Negatives per transition drawn from D's non-expert training transitions, with their own
    /// actions (needs a mixed D). Left out of a config file when 0, so earlier files read and
    /// compare as they were.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub data_negatives: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

fn is_false(b: &bool) -> bool {
    !*b
}

impl Contrast {
    /// Negatives per transition of the reward batch: made from it (uniform actions, perturbed
    /// states) and drawn from D's non-expert part.
    fn negatives(&self) -> usize {
        self.action_negatives + self.state_negatives + self.data_negatives
    }
}

/// A centring term in the reward step (docs/reward-robustness.md, lever 3):
///
/// ```text
/// L(θ) += λ_g (mean_{D_E} r_θ − c₀)²        (over the batch's own transitions)
/// ```
///
/// Without terminals the bi-level map has no fixed point along constant shifts of r (r → r + c
/// moves Q, V̂ and the target by the same c/(1 − γ), c): the reward's level on D_E drifts every
/// outer iteration (docs/results.md, "Does the outer loop reach a fixed point?"). The term pins
/// that level to c₀ and so gives the shift direction a fixed point; SAC's non-negative scaling
/// removes any constant anyway, so what it can change is the learner's dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardCentring {
    /// λ_g, the weight of the squared distance of the batch's mean reward from c₀.
    pub weight: f64,
    /// c₀, the level the mean reward on the demonstrations is pulled to (default 0).
    #[serde(default)]
    pub level: f64,
}

/// A one-sided gradient penalty on the reward's inputs (docs/reward-robustness.md, lever 3; the
/// Lipschitz regulariser of "What Matters for Adversarial Imitation Learning", NeurIPS 2021):
///
/// ```text
/// L(θ) += λ mean_x̂ max(0, ‖∇ₓ f_θ(x̂)‖ − K)²,   x̂ = ε x + (1 − ε) x⁻,  ε ~ U(0, 1)
/// x  = [s; a] of a demonstration transition,   x⁻ = [s + σ·std(s)·ξ; u],  ξ ~ N(0, I), u ~ U([−1, 1]^d)
/// ```
///
/// one interpolate per transition of the batch, between the data and a negative off it (the
/// state perturbed, the action uniform), so the reward cannot rise or fall faster than K per unit
/// of input anywhere between the demonstrations and their surroundings. ∇ is with respect to the
/// networks' inputs (the standardised states under `input_normalisation`); with a bounded reward
/// it is f_θ's, before the tanh (which only flattens it). Exact for the ReLU reward net
/// ([`Mlp::input_gradient_penalty_above`], gradient-checked).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardGradientPenalty {
    /// λ, the penalty's weight.
    pub weight: f64,
    /// K: input-gradient norms up to K cost nothing.
    pub max_norm: f64,
    /// σ of the negative end's state perturbation, in units of each observation dimension's std
    /// on D.
    pub state_noise: f64,
}

/// The reward step's loss terms besides the regression, as [`reward_loss`] takes them.
#[derive(Debug, Clone, Copy, Default)]
struct ExtraTerms<'a> {
    contrast: Option<&'a Contrast>,
    centring: Option<&'a RewardCentring>,
}

/// The reward step's loss and its gradient with respect to each column's r_θ.
///
/// Columns `0..targets.len()` are regressed onto `targets` (the first `n_data` of them the batch's
/// own transitions, the rest alternatives); columns from `targets.len()` on are the contrast's
/// negatives. Without a contrast the loss is the regression's mean square alone.
fn reward_loss(r: &[f32], targets: &[f32], n_data: usize, extra: ExtraTerms) -> (f64, Vec<f32>) {
    let contrast = extra.contrast;
    let regressed = targets.len();
    let mut grad = vec![0.0f32; r.len()];
    // (Summed, then divided, and the gradient's factor taken once: the bits of the step
    // without a contrast are those of the regression as it was written before the contrast.)
    let scale = 2.0 / regressed as f32;
    let mut squares = 0.0f64;
    for c in 0..regressed {
        let residual = r[c] - targets[c];
        squares += (residual as f64).powi(2);
        grad[c] = residual * scale;
    }
    let mut loss = squares / regressed as f64;
    if let Some(k) = contrast {
        let negatives = r.len() - regressed;
        let (weight, l2) = (k.weight as f32, k.l2 as f32);
        if negatives > 0 {
            let mean_negative = r[regressed..].iter().map(|&x| x as f64).sum::<f64>() / negatives as f64;
            let mean_data = r[..n_data].iter().map(|&x| x as f64).sum::<f64>() / n_data as f64;
            loss += k.weight * (mean_negative - mean_data);
            for g in &mut grad[regressed..] {
                *g += weight / negatives as f32;
            }
            for g in &mut grad[..n_data] {
                *g -= weight / n_data as f32;
            }
        }
        // The scale term over the batch's transitions and the negatives (not the alternatives).
        let counted = n_data + negatives;
        let columns = (0..n_data).chain(regressed..r.len());
        for c in columns {
            loss += k.l2 * (r[c] as f64).powi(2) / counted as f64;
            grad[c] += 2.0 * l2 * r[c] / counted as f32;
        }
    }
    if let Some(g) = extra.centring {
        let mean = r[..n_data].iter().map(|&x| x as f64).sum::<f64>() / n_data as f64;
        loss += g.weight * (mean - g.level).powi(2);
        let d = (2.0 * g.weight * (mean - g.level) / n_data as f64) as f32;
        for v in &mut grad[..n_data] {
            *v += d;
        }
    }
    (loss, grad)
}

/// Which outer iteration's reward is the result.
///
/// The demonstrations' likelihood on the training transitions rises with every outer iteration,
/// but on held-out expert transitions it peaks early and then falls (on Hopper with 10
/// trajectories: best at iteration 3, down to a tenth of it by iteration 20) while the reward
/// drifts toward scoring off-expert behaviour — standing still — nearly as high as the expert's
/// gait. Choosing the iteration by held-out likelihood is the maximum-likelihood model selection
/// the method's own objective suggests, and it never looks at the true reward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum RewardSelection {
    /// The last outer iteration's reward.
    Last,
    /// The iteration with the highest held-out expert log-likelihood (M = 500); the loop stops
    /// once `patience` iterations in a row have not improved on it (or at `outer_iterations`).
    BestHeldOutLikelihood {
        /// Outer iterations in a row without a better held-out likelihood after which the loop
        /// stops (at least 1).
        patience: usize,
    },
    /// A rule that can see exploits: the iteration with the highest held-out likelihood among
    /// those whose reward passes the scripted check ([`crate::audit::scripted_check`]: the
    /// demonstrations' own learned return above that of every reward-free scripted behaviour —
    /// zero action, a hold of the initial pose, full torque, uniform random actions — under
    /// `scaling`, run in the task's simulator); while no iteration passes, the one of the largest
    /// margin. The held-out likelihood cannot see an exploit: its gap between iterations mostly
    /// reflects V̂'s sample count (docs/results.md, "Does the outer loop reach a fixed point?").
    /// Neither the task's reward nor an expert policy enters the rule. The loop stops once
    /// `patience` iterations in a row have not improved on the choice. Needs the task.
    AuditedHeldOutLikelihood {
        /// Outer iterations in a row without a better choice after which the loop stops (at
        /// least 1).
        patience: usize,
        /// Episodes per scripted behaviour (1 to 100; the audit's 5 by default).
        #[serde(default = "default_scripted_episodes")]
        episodes: usize,
        /// The scaling the check pays the reward under: the one SAC will see (non-negative by
        /// default; `bicql run` replaces it with the run's `--reward-scaling`).
        #[serde(default)]
        scaling: crate::reward::RewardScaling,
    },
}

fn default_scripted_episodes() -> usize {
    crate::audit::AuditOptions::default().episodes
}

impl RewardSelection {
    /// What the rule ranks iteration `stats` by (the higher the better): the held-out likelihood,
    /// and for [`RewardSelection::AuditedHeldOutLikelihood`] every iteration that passes the
    /// scripted check above every one that does not, those ranked by their margin (`Last` takes
    /// the latest, whatever its rank).
    fn rank(&self, stats: &IterationStats) -> (u8, f64) {
        // A NaN ranks lowest (as the old `>` never chose one over a number).
        let likelihood = stats.held_out_log_likelihood.filter(|v| !v.is_nan()).unwrap_or(f64::NEG_INFINITY);
        match self {
            RewardSelection::Last | RewardSelection::BestHeldOutLikelihood { .. } => (1, likelihood),
            RewardSelection::AuditedHeldOutLikelihood { .. } => {
                match stats.scripted_check.as_ref().map(|c| c.min_margin) {
                    Some(m) if m > 0.0 => (1, likelihood),
                    Some(m) if m.is_finite() => (0, m),
                    _ => (0, f64::NEG_INFINITY),
                }
            }
        }
    }

    /// Why iteration `selected` (1-based) of `history` was chosen, for reports: e.g. `the best
    /// held-out expert log-likelihood`.
    pub fn reason(history: &[IterationStats], selected: usize) -> String {
        let Some(chosen) = selected.checked_sub(1).and_then(|i| history.get(i)) else {
            return "no iteration has finished".into();
        };
        match &chosen.scripted_check {
            None => "the best held-out expert log-likelihood".into(),
            Some(c) if c.min_margin > 0.0 => format!(
                "the best held-out expert log-likelihood among the iterations whose reward pays the demonstrations \
                 more than every scripted behaviour (its smallest margin {:.2}, {})",
                c.min_margin, c.worst_set
            ),
            Some(c) => format!(
                "no iteration's reward paid the demonstrations more than every scripted behaviour; this one came \
                 closest (margin {:.2}, {})",
                c.min_margin, c.worst_set
            ),
        }
    }

    /// The iteration (1-based) this rule chooses from a whole `history` (patience aside: every
    /// iteration of it is a candidate); 0 for an empty one. The learner makes the same choice as
    /// it goes.
    ///
    /// ```
    /// use bicql_core::audit::ScriptedCheck;
    /// use bicql_core::bicql::{IterationStats, RewardSelection};
    /// use bicql_core::reward::RewardScaling;
    /// let row = |iteration, held_out, margin| IterationStats {
    ///     iteration,
    ///     held_out_log_likelihood: Some(held_out),
    ///     scripted_check: Some(ScriptedCheck { min_margin: margin, ..Default::default() }),
    ///     ..Default::default()
    /// };
    /// // Iteration 2 is the most likely on held-out data, but a scripted behaviour is paid more than the
    /// // demonstrations there; of the iterations that pass, 3 is the most likely.
    /// let history = [row(1, 0.5, 2.0), row(2, 2.0, -1.0), row(3, 1.0, 0.5)];
    /// assert_eq!(RewardSelection::BestHeldOutLikelihood { patience: 5 }.choose(&history), 2);
    /// let audited = RewardSelection::AuditedHeldOutLikelihood { patience: 5, episodes: 5, scaling: RewardScaling::NonNegative };
    /// assert_eq!(audited.choose(&history), 3);
    /// assert_eq!(RewardSelection::Last.choose(&history), 3);
    /// ```
    pub fn choose(&self, history: &[IterationStats]) -> usize {
        if matches!(self, RewardSelection::Last) {
            return history.len();
        }
        // The first of the best: a later iteration must rank strictly higher to be chosen.
        let mut chosen: usize = 0;
        for i in 1..=history.len() {
            let (candidate, best) = (self.rank(&history[i - 1]), chosen.checked_sub(1).map(|c| self.rank(&history[c])));
            if best.is_none_or(|b| candidate.0.cmp(&b.0).then(candidate.1.total_cmp(&b.1)).is_gt()) {
                chosen = i;
            }
        }
        chosen
    }
}

/// α tuned toward a target conservative gap `mean(V̂(s) − Q(s, a))` (Lagrangian CQL).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdaptiveAlpha {
    /// The conservative gap α is tuned toward: log α rises while the batch's gap is above it
    /// and falls while it is below.
    pub target_gap: f64,
    /// Adam learning rate of log α.
    pub lr: f64,
}

/// The support gate put on the saved reward ([`crate::support`]): the reward is paid in full near
/// the demonstrations and falls toward 0 away from them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupportGate {
    /// What the distance to the demonstrations is measured on (s, or [s; a]).
    pub features: SupportFeatures,
    /// d₀ as a multiple of the median distance between demonstrations.
    pub width: f64,
    /// The occupancy gate (each demonstration point pays for a share of an episode's steps, so
    /// standing where the demonstrations passed once stops paying) instead of the
    /// nearest-neighbour gate; see [`crate::support::Support::coupled_gate`].
    #[serde(default)]
    pub occupancy: bool,
    /// With `occupancy`: each demonstration point pays for `occupancy_slack` times its share of
    /// an episode's [`EPISODE_STEPS`] (≥ 1). At 1 an episode is coupled to the whole support, so
    /// its last steps are paid from what is left far away — the expert's own episodes too,
    /// whose last 100 steps are paid a fifth of their middle on Walker2d (`bicql paid --along`);
    /// above 1 a demonstration-like episode keeps finding fresh points to its end, while
    /// revisiting the same states still uses their neighbourhood up. Screened at 2 on Walker2d
    /// (docs/results.md, "Session 21"): the expert is paid to the end, but SAC ended lower on both
    /// screening seeds, so the presets keep 1. Left out of config files at 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub occupancy_slack: f64,
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

impl SupportGate {
    /// The demonstrations' mass, in agent steps, that one episode is coupled against: none for
    /// the nearest-neighbour gate, else `occupancy_slack` × [`EPISODE_STEPS`].
    ///
    /// ```
    /// use bicql_core::bicql::SupportGate;
    /// use bicql_core::support::SupportFeatures;
    /// let gate = SupportGate { features: SupportFeatures::States, width: 3.0, occupancy: true, occupancy_slack: 2.0 };
    /// assert_eq!(gate.episode_mass(), Some(2000));
    /// assert_eq!(SupportGate { occupancy: false, ..gate }.episode_mass(), None);
    /// ```
    pub fn episode_mass(&self) -> Option<usize> {
        self.occupancy.then(|| (self.occupancy_slack * EPISODE_STEPS as f64).round() as usize)
    }
}

/// Potential-based shaping toward the demonstrations' states, put on the saved reward
/// ([`crate::shaping`]): Φ(s) = β · g(d(s)) with the gate's Cauchy kernel on states, and the agent
/// is paid F = γ Φ(s') − Φ(s) on top of the reward while it trains (no change of its optimum).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PotentialShapingConfig {
    /// β, the potential on a demonstration state, in units of the non-negatively scaled reward
    /// (whose std on the data is 1).
    pub scale: f64,
    /// d₀ of the kernel as a multiple of the median distance between demonstration states.
    pub width: f64,
}

/// The episodes an occupancy gate is sized for: the tasks' time limit (Gymnasium's 1000 steps).
pub const EPISODE_STEPS: usize = 1000;

/// A named variant of the method, applied on top of a budget's configuration.
/// [`BiCqlConfig::default`] is the paper's learner; the command line's default preset (and
/// `Preset::default()`) is [`Preset::Gated`], chosen by the screening in docs/results.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The paper's Algorithm 1 as it stands: the reward as learned, no gate.
    Paper,
    /// The paper's learner, its saved reward gated by the occupancy of the demonstrations
    /// (docs/results.md, "The support gate"): of their states at width 3 × the median neighbour
    /// distance, except on Ant, where that width let a different gait through (its SAC policy
    /// was paid more than the expert) and the gate is on state-action pairs at width 1
    /// ([`Preset::gate_for`]; docs/results.md, "Ant's gate").
    #[default]
    Gated,
}

impl Preset {
    /// Every preset, by its command-line name.
    pub const ALL: [Preset; 2] = [Preset::Paper, Preset::Gated];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Gated => "gated",
        }
    }

    /// `config` with this variant's fields set, for `task` (None: a dataset of no known task,
    /// which gets the gate of the locomotion tasks other than Ant).
    ///
    /// ```
    /// use bicql_core::bicql::{BiCqlConfig, Preset};
    /// use bicql_core::support::SupportFeatures;
    /// use bicql_envs::Task;
    /// let hopper = Preset::Gated.apply(Some(Task::Hopper), BiCqlConfig::default()).support_gate.unwrap();
    /// let ant = Preset::Gated.apply(Some(Task::Ant), BiCqlConfig::default()).support_gate.unwrap();
    /// assert_eq!((hopper.features, hopper.width), (SupportFeatures::States, 3.0));
    /// assert_eq!((ant.features, ant.width), (SupportFeatures::StateActions, 1.0));
    /// assert_eq!(Preset::Paper.apply(Some(Task::Ant), BiCqlConfig::default()), BiCqlConfig::default());
    /// ```
    pub fn apply(self, task: Option<Task>, config: BiCqlConfig) -> BiCqlConfig {
        match self {
            Preset::Paper => BiCqlConfig { support_gate: None, ..config },
            Preset::Gated => BiCqlConfig { support_gate: Some(Preset::gate_for(task)), ..config },
        }
    }

    /// The gated preset's gate on `task`. Ant's 27-dimensional states at width 3 let SAC's own
    /// gait (71 % of the expert's true return) be paid 4.3 per step against the expert's 3.8;
    /// on state-action pairs at width 1 the same reward pays it 1.1 against 1.9, and SAC
    /// screened on such a reward (seed-0 demonstrations, SAC seed 100, 250k env steps) walked
    /// (1019) where the width-3 gate left it at −967. Width 1 made SAC stand still on Walker2d,
    /// so the other tasks keep width 3 on states.
    pub fn gate_for(task: Option<Task>) -> SupportGate {
        match task {
            Some(Task::Ant) => SupportGate {
                features: SupportFeatures::StateActions,
                width: 1.0,
                occupancy: true,
                occupancy_slack: 1.0,
            },
            _ => SupportGate { features: SupportFeatures::States, width: 3.0, occupancy: true, occupancy_slack: 1.0 },
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown preset {s:?}; expected one of paper, gated"))
    }
}

/// Every hyperparameter of BiCQL-ML. In JSON any field may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BiCqlConfig {
    /// Outer iterations (each: K_Q critic steps, then K_R reward steps).
    pub outer_iterations: usize,
    /// Critic steps per outer iteration, K_Q.
    pub q_steps: usize,
    /// Reward steps per outer iteration, K_R.
    pub reward_steps: usize,
    /// Transitions per step.
    pub batch_size: usize,
    /// Discount factor γ.
    pub gamma: f64,
    /// Temperature τ of the Boltzmann policy (the paper: 1).
    pub temperature: f64,
    /// Weight α of the conservative penalty (the start value when adaptive).
    pub alpha: f64,
    /// Tune α toward a target conservative gap (Lagrangian CQL); none: α stays `alpha`.
    pub adaptive_alpha: Option<AdaptiveAlpha>,
    /// Actions sampled per state for V̂, M.
    pub num_samples: usize,
    /// The proposal q the M actions of V̂ are drawn from.
    pub proposal: Proposal,
    /// How the target critic φ̄ follows the critic φ.
    pub target_update: TargetUpdate,
    /// The transitions the upper level regresses r_θ on.
    pub reward_data: RewardData,
    /// Alternative actions per transition in the reward regression (0: the paper's regression
    /// at the data's actions only); see the reward step.
    pub reward_alternatives: usize,
    /// What r_θ is regressed onto (the paper: the inverse Bellman target). Left out of a config
    /// file when it is the paper's, so earlier runs' files read and compare as they were.
    #[serde(skip_serializing_if = "RewardTarget::is_inverse_bellman")]
    pub reward_target: RewardTarget,
    /// R of a bounded reward r_θ = R·tanh(f_θ/R), with the critic's bootstrap V̂(s') clipped to
    /// [−R, R]/(1 − γ) (docs/reward-robustness.md lever 3; none: the paper's linear head). Left
    /// out of a config file when none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward_bound: Option<f64>,
    /// A contrast against offline negatives in the reward step (none: the paper's regression
    /// alone). Left out of a config file when none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contrast: Option<Contrast>,
    /// A centring term on the reward's level on D_E (none: the paper's regression). Left out of a
    /// config file when none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward_centring: Option<RewardCentring>,
    /// A one-sided gradient penalty on the reward's inputs (none: the paper's regression). Left
    /// out of a config file when none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward_gradient_penalty: Option<RewardGradientPenalty>,
    /// Standardise the states the critic and the reward see by their mean and std on D (the
    /// actions are in [−1, 1] already); the saved reward and critic take raw states, the
    /// standardisation folded into their first layers ([`StateNormaliser`]). Off: the paper's raw
    /// inputs. Left out of a config file when off.
    #[serde(skip_serializing_if = "is_false")]
    pub input_normalisation: bool,
    /// What r_θ reads: `[s; a]` (the paper), s or s' alone ([`RewardInputs`]). A reward of one
    /// state is regressed at the data's transitions only, so it takes no `reward_alternatives`,
    /// `contrast`, `reward_gradient_penalty` or `reward_bound`. Left out of a config file when it
    /// is the paper's.
    #[serde(skip_serializing_if = "RewardInputs::is_state_action")]
    pub reward_inputs: RewardInputs,
    /// Which outer iteration's reward is the result.
    pub reward_selection: RewardSelection,
    /// Adam learning rate of the critic.
    pub q_lr: f64,
    /// Adam learning rate of the reward net.
    pub reward_lr: f64,
    /// Hidden widths of the critic and the reward nets.
    pub hidden: Vec<usize>,
    /// Fraction of D's transitions held out of training, for the reward–true-reward correlation.
    pub held_out_fraction: f64,
    /// Transitions of the fixed probe set on which the reward change is measured.
    pub probe_size: usize,
    /// Seed of the initial weights, of the held-out and probe split, and of every batch and
    /// proposal sample.
    pub seed: u64,
    /// The support gate of every saved reward (none: the paper's reward as learned; the
    /// learner itself is the same either way).
    pub support_gate: Option<SupportGate>,
    /// Potential-based shaping on every saved reward (none: the agent is paid the reward alone).
    /// Left out of a config file when none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub potential_shaping: Option<PotentialShapingConfig>,
}

impl Default for BiCqlConfig {
    fn default() -> Self {
        BiCqlConfig {
            outer_iterations: 20,
            q_steps: 1000,
            reward_steps: 200,
            batch_size: 256,
            gamma: 0.99,
            temperature: 1.0,
            // α = 1 left the demonstrations' likelihood near the uniform policy's in a probe
            // (examples/irl_probe.rs); α = 5 (CQL's usual MuJoCo value) made it rise.
            alpha: 5.0,
            adaptive_alpha: None,
            num_samples: 10,
            // Half of the M actions around the data's action (σ = 0.2), half uniform: with
            // uniform samples alone V̂ fell tens of units under V on Hopper and the reward grew
            // without bound (docs/architecture.md, "The soft value's proposal").
            proposal: Proposal::Mixture { gaussian_share: 0.5, std: 0.2 },
            target_update: TargetUpdate::Periodic { every: 1000 },
            reward_data: RewardData::Expert,
            reward_alternatives: 0,
            reward_target: RewardTarget::InverseBellman,
            reward_bound: None,
            contrast: None,
            reward_centring: None,
            reward_gradient_penalty: None,
            input_normalisation: false,
            reward_inputs: RewardInputs::StateAction,
            reward_selection: RewardSelection::BestHeldOutLikelihood { patience: 5 },
            q_lr: 3e-4,
            reward_lr: 3e-4,
            hidden: vec![256, 256],
            held_out_fraction: 0.05,
            probe_size: 1024,
            seed: 0,
            support_gate: None,
            potential_shaping: None,
        }
    }
}

impl BiCqlConfig {
    /// The learner at a compute budget (the paper's learner: apply a [`Preset`] for a variant).
    /// `Default` is [`BiCqlConfig::default`].
    ///
    /// ```
    /// use bicql_core::{bicql::BiCqlConfig, budget::Budget};
    /// assert_eq!(BiCqlConfig::for_budget(Budget::Default), BiCqlConfig::default());
    /// assert_eq!(BiCqlConfig::for_budget(Budget::Quick).outer_iterations, 5);
    /// ```
    pub fn for_budget(budget: crate::budget::Budget) -> BiCqlConfig {
        use crate::budget::Budget;
        let base = BiCqlConfig::default();
        match budget {
            Budget::Quick => BiCqlConfig { outer_iterations: 5, q_steps: 500, reward_steps: 100, ..base },
            Budget::Default => BiCqlConfig { outer_iterations: 20, q_steps: 1000, reward_steps: 200, ..base },
            Budget::Full => BiCqlConfig { outer_iterations: 50, q_steps: 2000, reward_steps: 500, ..base },
        }
    }
}

impl BiCqlConfig {
    /// Checks the values, naming the field that is off.
    pub fn validate(&self) -> Result<(), BiCqlError> {
        let bad = |field: &str, why: &str| Err(BiCqlError::Config(format!("{field}: {why}")));
        if self.outer_iterations == 0 || self.q_steps == 0 || self.batch_size == 0 || self.num_samples == 0 {
            return bad("outer_iterations/q_steps/batch_size/num_samples", "must be at least 1");
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return bad("gamma", "must lie in [0, 1)");
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad("temperature", "must be a positive number");
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return bad("alpha", "must be a number ≥ 0");
        }
        if !(0.0..0.5).contains(&self.held_out_fraction) {
            return bad("held_out_fraction", "must lie in [0, 0.5)");
        }
        for (field, lr) in [("q_lr", self.q_lr), ("reward_lr", self.reward_lr)] {
            if !(lr.is_finite() && lr > 0.0) {
                return bad(field, "must be a positive number");
            }
        }
        if let Some(why) = crate::nn::hidden_problem(&self.hidden) {
            return bad("hidden", &why);
        }
        let critic_rows = self.batch_size.saturating_mul(self.num_samples);
        if let Some(why) = crate::nn::batch_problem(critic_rows) {
            return bad("batch_size × num_samples (the rows of a critic step)", &why);
        }
        if let Some(adaptive) = self.adaptive_alpha {
            if !(adaptive.lr.is_finite() && adaptive.lr > 0.0) {
                return bad("adaptive_alpha.lr", "must be a positive number");
            }
            if !adaptive.target_gap.is_finite() {
                return bad("adaptive_alpha.target_gap", "must be a finite number");
            }
        }
        if let TargetUpdate::Periodic { every: 0 } = self.target_update {
            return bad("target_update.every", "must be at least 1");
        }
        self.proposal.validate().map_err(BiCqlError::Config)?;
        if let Some(gate) = self.support_gate {
            if !(gate.width.is_finite() && gate.width > 0.0) {
                return bad("support_gate.width", "must be a positive number");
            }
            if !(gate.occupancy_slack.is_finite() && gate.occupancy_slack >= 1.0) {
                return bad(
                    "support_gate.occupancy_slack",
                    "must be a number ≥ 1 (1: an episode against the whole support)",
                );
            }
        }
        if let Some(shaping) = self.potential_shaping {
            if !(shaping.scale.is_finite() && shaping.scale > 0.0) {
                return bad("potential_shaping.scale", "must be a positive number");
            }
            if !(shaping.width.is_finite() && shaping.width > 0.0) {
                return bad("potential_shaping.width", "must be a positive number");
            }
        }
        if let Some(bound) = self.reward_bound {
            if !(bound.is_finite() && bound > 0.0) {
                return bad("reward_bound", "must be a positive number (or left out: an unbounded reward)");
            }
        }
        if let Some(c) = self.contrast {
            if !(c.weight.is_finite() && c.weight >= 0.0) {
                return bad("contrast.weight", "must be a number ≥ 0");
            }
            if !(c.l2.is_finite() && c.l2 > 0.0) {
                return bad("contrast.l2", "must be a positive number (without it the contrast has no minimum)");
            }
            if c.negatives() == 0 {
                return bad(
                    "contrast.action_negatives/state_negatives/data_negatives",
                    "at least one negative per transition",
                );
            }
            if !(c.state_noise.is_finite() && c.state_noise >= 0.0) {
                return bad("contrast.state_noise", "must be a number ≥ 0");
            }
        }
        if let Some(g) = self.reward_centring {
            if !(g.weight.is_finite() && g.weight >= 0.0) {
                return bad("reward_centring.weight", "must be a number ≥ 0");
            }
            if !g.level.is_finite() {
                return bad("reward_centring.level", "must be a finite number");
            }
        }
        if let Some(p) = self.reward_gradient_penalty {
            if !(p.weight.is_finite() && p.weight >= 0.0) {
                return bad("reward_gradient_penalty.weight", "must be a number ≥ 0");
            }
            if !(p.max_norm.is_finite() && p.max_norm >= 0.0) {
                return bad("reward_gradient_penalty.max_norm", "must be a number ≥ 0");
            }
            if !(p.state_noise.is_finite() && p.state_noise >= 0.0) {
                return bad("reward_gradient_penalty.state_noise", "must be a number ≥ 0");
            }
        }
        if !self.reward_inputs.is_state_action() {
            let offending = [
                ("reward_alternatives", self.reward_alternatives > 0),
                ("contrast", self.contrast.is_some()),
                ("reward_gradient_penalty", self.reward_gradient_penalty.is_some()),
                ("reward_bound", self.reward_bound.is_some()),
            ];
            if let Some((field, _)) = offending.iter().find(|(_, set)| *set) {
                return bad(
                    field,
                    "works on a reward of [s; a] only; with reward_inputs \"state\" or \"next_state\" leave it out",
                );
            }
        }
        if let RewardSelection::AuditedHeldOutLikelihood { episodes, .. } = self.reward_selection {
            if !(1..=100).contains(&episodes) {
                return bad("reward_selection.episodes", "must lie in 1..=100");
            }
        }
        if let RewardSelection::BestHeldOutLikelihood { patience }
        | RewardSelection::AuditedHeldOutLikelihood { patience, .. } = self.reward_selection
        {
            if patience == 0 {
                return bad("reward_selection.patience", "must be at least 1");
            }
            if self.held_out_fraction == 0.0 {
                return bad(
                    "reward_selection",
                    "best_held_out_likelihood and audited_held_out_likelihood need held-out transitions: set held_out_fraction > 0 or reward_selection {\"kind\": \"last\"}",
                );
            }
        }
        Ok(())
    }
}

/// Why BiCQL-ML stopped.
#[derive(Debug, Error)]
pub enum BiCqlError {
    /// A value of the [`BiCqlConfig`] is out of range ([`BiCqlConfig::validate`]; the message
    /// names the field).
    #[error("invalid BiCQL-ML configuration: {0}")]
    Config(String),
    /// The dataset cannot be learned from as configured: no expert transition is left for
    /// training, fewer than two distinct ones for the support gate, or the selected iteration's
    /// saved reward cannot be read back.
    #[error("{0}")]
    Data(String),
    /// The networks could not be built, or the optimisers' state does not fit them.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// The output folder is locked by another process, or a file of it could not be read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A statistic of an outer iteration, or a weight after it, is not finite; the iteration's
    /// checkpoint is not written.
    #[error("BiCQL-ML diverged in outer iteration {iteration}: {what} is not finite; the last good checkpoint is {checkpoint}")]
    Diverged {
        /// The outer iteration (from 1) that diverged.
        iteration: usize,
        /// What was not finite, e.g. `the Bellman error` or `a network weight`.
        what: String,
        /// The latest complete checkpoint's folder, or `none (no iteration had finished)`.
        checkpoint: String,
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
    /// The scripted check of [`RewardSelection::AuditedHeldOutLikelihood`] could not run (the
    /// task's simulator failed, or the dataset holds no expert episode).
    #[error("the scripted check of reward_selection: {0}")]
    Audit(#[from] crate::audit::AuditError),
}

impl From<OpenError> for BiCqlError {
    fn from(e: OpenError) -> Self {
        match e {
            OpenError::Store(e) => BiCqlError::Store(e),
            OpenError::Refused { dir, why } => BiCqlError::Resume { dir, why },
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Data: D, D_E, held-out rows, the probe set
// ---------------------------------------------------------------------------------------------

/// One batch as critic inputs: `[s; a]`, `s'`, `1 − d`, and the data's action at `s'` (the
/// next row's action where the episode goes on, else `a` again): the centre of a mixture
/// proposal at `s'`.
#[derive(Debug, Clone)]
pub(crate) struct Batch {
    pub(crate) state_actions: DMatrix<f32>,
    pub(crate) next_obs: DMatrix<f32>,
    pub(crate) not_done: DMatrix<f32>,
    pub(crate) next_actions: DMatrix<f32>,
}

impl Batch {
    fn states(&self, obs_dim: usize) -> DMatrix<f32> {
        self.state_actions.rows(0, obs_dim).into_owned()
    }

    fn actions(&self, obs_dim: usize) -> DMatrix<f32> {
        let a = self.state_actions.nrows() - obs_dim;
        self.state_actions.rows(obs_dim, a).into_owned()
    }
}

/// The dataset split for training.
#[derive(Debug, Clone)]
struct Splits {
    train: Vec<usize>,
    train_expert: Vec<usize>,
    /// The training transitions of D's non-expert part (a mixed D), the contrast's data negatives.
    train_other: Vec<usize>,
    held_out: Vec<usize>,
    probe: Vec<usize>,
}

fn splits(data: &Dataset, config: &BiCqlConfig) -> Result<Splits, BiCqlError> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5917_0000);
    let mut rows: Vec<usize> = (0..data.len()).collect();
    rows.shuffle(&mut rng);
    let held = ((data.len() as f64 * config.held_out_fraction) as usize).min(data.len().saturating_sub(1));
    let held_out: Vec<usize> = rows[..held].to_vec();
    let mut train: Vec<usize> = rows[held..].to_vec();
    train.sort_unstable();
    let train_expert: Vec<usize> = train.iter().copied().filter(|&i| data.is_expert[i]).collect();
    if train_expert.is_empty() {
        return Err(BiCqlError::Data("no expert transition is left for training (infos/is_expert)".into()));
    }
    let train_other: Vec<usize> = train.iter().copied().filter(|&i| !data.is_expert[i]).collect();
    if config.contrast.is_some_and(|c| c.data_negatives > 0) && train_other.is_empty() {
        return Err(BiCqlError::Data(
            "contrast.data_negatives needs non-expert transitions in the dataset, and every training transition is \
             marked expert (infos/is_expert): make a mixed D with `bicql dataset --kind mixed`, or set data_negatives \
             to 0"
                .into(),
        ));
    }
    let probe: Vec<usize> =
        (0..config.probe_size.min(data.len())).map(|_| rows[rng.gen_range(0..rows.len())]).collect();
    Ok(Splits { train, train_expert, train_other, held_out, probe })
}

/// The standardisation of states under `input_normalisation`: each observation dimension's
/// mean and std on D (a dimension constant on D keeps std 1). The learner trains on
/// [`StateNormaliser::apply`]'s copy of D; its saved reward and critic take raw states, the map
/// folded into their first layer ([`StateNormaliser::fold`]).
///
/// ```
/// use bicql_core::bicql::StateNormaliser;
/// use bicql_core::dataset::random_transitions;
/// use bicql_core::nn::{Activation, Init, Mlp, MlpTape};
/// use rand::SeedableRng;
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
/// let mut data = random_transitions(3, 2, 50, &mut rng);
/// data.observations.iter_mut().for_each(|x| *x = 10.0 * *x + 4.0);
/// let normaliser = StateNormaliser::fit(&data);
/// let net = Mlp::new(&[5, 8, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
/// // The folded net on raw inputs is the net on standardised ones.
/// let raw = data.state_actions(&[0, 1, 2]);
/// let standardised = normaliser.apply(&data).state_actions(&[0, 1, 2]);
/// let mut tape = MlpTape::default();
/// let on_standardised = net.forward(&standardised, &mut tape).clone();
/// let on_raw = normaliser.fold(&net).forward(&raw, &mut tape).clone();
/// assert!((on_raw - on_standardised).amax() < 1e-4);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct StateNormaliser {
    /// Each observation dimension's mean on D.
    pub mean: Vec<f32>,
    /// Each observation dimension's std on D (1 where it is 0 or not finite).
    pub std: Vec<f32>,
}

impl StateNormaliser {
    /// The mean and std of every observation dimension over D's states.
    pub fn fit(data: &Dataset) -> StateNormaliser {
        let (mean, std) = (0..data.obs_dim)
            .map(|d| {
                let values: Vec<f64> = (0..data.len()).map(|i| data.obs(i)[d] as f64).collect();
                let (m, s) = mean_std(&values);
                (m as f32, if s > 0.0 && s.is_finite() { s as f32 } else { 1.0 })
            })
            .unzip();
        StateNormaliser { mean, std }
    }

    /// D with every state and next state standardised (actions, rewards and flags as they are).
    pub fn apply(&self, data: &Dataset) -> Dataset {
        let o = data.obs_dim;
        let standardise = |xs: &[f32]| -> Vec<f32> {
            xs.iter().enumerate().map(|(i, &x)| (x - self.mean[i % o]) / self.std[i % o]).collect()
        };
        Dataset {
            observations: standardise(&data.observations),
            next_observations: standardise(&data.next_observations),
            ..data.clone()
        }
    }

    /// A network on raw `[s; a]` equal (to rounding) to `net` on `[(s − mean)/std; a]`: the first
    /// layer's weights of state inputs divided by their std, its bias less their mean's share.
    pub fn fold(&self, net: &Mlp) -> Mlp {
        let mut folded = net.clone();
        let first = &mut folded.layers[0];
        for row in 0..first.weight.nrows() {
            let mut shift = 0.0f64;
            for (i, (&m, &s)) in self.mean.iter().zip(&self.std).enumerate() {
                let w = first.weight[(row, i)] as f64 / s as f64;
                shift += w * m as f64;
                first.weight[(row, i)] = w as f32;
            }
            first.bias[row] = (first.bias[row] as f64 - shift) as f32;
        }
        folded
    }
}

fn batch_of(data: &Dataset, rows: &[usize]) -> Batch {
    let (o, a, n) = (data.obs_dim, data.act_dim, rows.len());
    let state_actions = data.state_actions(rows);
    let mut next_obs = DMatrix::zeros(o, n);
    let mut not_done = DMatrix::zeros(1, n);
    let mut next_actions = DMatrix::zeros(a, n);
    for (j, &i) in rows.iter().enumerate() {
        next_obs.column_mut(j).copy_from_slice(data.next_obs(i));
        not_done[j] = if data.terminals[i] { 0.0 } else { 1.0 };
        next_actions.column_mut(j).copy_from_slice(data.action(next_row(data, i)));
    }
    Batch { state_actions, next_obs, not_done, next_actions }
}

/// The row that continues row `i`'s episode (its observation is row i's next observation), or
/// `i` itself at an episode's end.
fn next_row(data: &Dataset, i: usize) -> usize {
    let continues =
        i + 1 < data.len() && !data.terminals[i] && !data.timeouts[i] && data.obs(i + 1) == data.next_obs(i);
    if continues {
        i + 1
    } else {
        i
    }
}

fn sample_rows(rows: &[usize], n: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    (0..n).map(|_| rows[rng.gen_range(0..rows.len())]).collect()
}

// ---------------------------------------------------------------------------------------------
// The learner
// ---------------------------------------------------------------------------------------------

/// What one outer iteration measured (one row of `iterations.csv`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationStats {
    /// The outer iteration, from 1.
    pub iteration: usize,
    /// mean over D_E of (Q(s, a) − V̂(s))/τ: the demonstrations' log-likelihood under π_Q.
    pub expert_log_likelihood: f64,
    /// mean |r_k − r_{k−1}| on the probe set (the fixed point of Theorem 1 makes it 0); none
    /// at the first iteration.
    pub reward_change: Option<f64>,
    /// Mean of r_θ over the probe set's expert transitions.
    pub reward_mean_expert: f64,
    /// Population standard deviation (÷ n) of r_θ over the probe set's expert transitions.
    pub reward_std_expert: f64,
    /// Mean of r_θ over the probe set's non-expert transitions of D (none when there are none,
    /// as when D = D_E).
    pub reward_mean_other: Option<f64>,
    /// Their population standard deviation (none likewise).
    pub reward_std_other: Option<f64>,
    /// Pearson and Spearman correlation of r_θ with the true reward on held-out transitions
    /// (none without held-out transitions).
    pub pearson_true_reward: Option<f64>,
    /// Spearman's rank correlation of r_θ with the true reward on the same transitions (none
    /// likewise, or when undefined).
    pub spearman_true_reward: Option<f64>,
    /// ½ mean (Q − y)² of the last critic batch.
    pub bellman_error: f64,
    /// mean (V̂(s) − Q(s, a)) of the last critic batch.
    pub cql_gap: f64,
    /// mean |Q(s, a)| of the last critic batch.
    pub q_scale: f64,
    /// The conservative weight α at the iteration's end.
    pub alpha: f64,
    /// mean V̂ on expert states (up to 64 of them) with M = 10 samples.
    pub soft_value_m10: f64,
    /// The same with M = 50.
    pub soft_value_m50: f64,
    /// The same with M = 500.
    pub soft_value_m500: f64,
    /// mean (r_θ − t)² of the last reward batch (alternatives included); none when
    /// `reward_steps` is 0.
    pub reward_loss: Option<f64>,
    /// mean over held-out expert transitions of (Q(s, a) − V̂(s))/τ with M = 500: the
    /// demonstrations' likelihood on data the learner never trained on (none without any).
    #[serde(default)]
    pub held_out_log_likelihood: Option<f64>,
    /// The scripted check of the iteration's reward (only under
    /// [`RewardSelection::AuditedHeldOutLikelihood`]; also in `scripted_check.csv`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scripted_check: Option<crate::audit::ScriptedCheck>,
}

/// The critic, its target, the reward net and their optimisers.
#[derive(Debug, Clone)]
pub struct BiCqlLearner {
    /// The critic Q_φ(s, a): `[s; a]` → one value.
    pub q: Mlp,
    /// The target critic Q_φ̄, whose V̂_φ̄(s') enters the lower level's target y.
    pub q_target: Mlp,
    /// The reward r_θ(s, a): `[s; a]` → one value, the critic's shape.
    pub reward: Mlp,
    state: LearnerState,
    config: BiCqlConfig,
    obs_dim: usize,
    /// Each observation dimension's std on D (1 until [`BiCqlLearner::set_observation_std`]):
    /// the unit of the contrast's and the gradient penalty's state perturbations.
    obs_std: Vec<f32>,
    // Scratch.
    tapes: Tapes,
    log_q: Vec<f32>,
    q_grads: MlpGrads,
    reward_grads: MlpGrads,
}

/// What of the learner a checkpoint holds besides its networks: the optimisers' moments, log α
/// and the critic steps taken (which time the target's copies).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LearnerState {
    q_adam: Adam,
    reward_adam: Adam,
    alpha_adam: Adam,
    log_alpha: f32,
    q_steps_done: u64,
}

/// The learner's autodiff tapes, one per kind of pass (a pass overwrites its tape's buffers;
/// a backward pass reads the forward pass's tape).
#[derive(Debug, Clone, Default)]
struct Tapes {
    /// Q_φ at the data's actions (and, in the reward step, at the alternatives).
    q_data: MlpTape,
    /// Q_φ at the proposal's actions: V̂_φ.
    q_sampled: MlpTape,
    /// Q_φ̄ at the proposal's actions on s': V̂_φ̄(s') of the critic's target.
    q_target: MlpTape,
    /// r_θ.
    reward: MlpTape,
    /// r_θ at the gradient penalty's interpolates.
    penalty: MlpTape,
}

/// Which critic a soft value V̂ is taken of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Critic {
    /// Q_φ, the critic being trained.
    Online,
    /// Q_φ̄, its target.
    Target,
}

/// What one critic step measured.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct QStepStats {
    bellman_error: f64,
    cql_gap: f64,
    q_scale: f64,
}

impl BiCqlLearner {
    /// Fresh networks: the critic with PyTorch's default init, the reward Xavier-initialised
    /// (Algorithm 1, line 1).
    pub fn new(obs_dim: usize, act_dim: usize, config: &BiCqlConfig) -> Result<BiCqlLearner, NnError> {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let sizes: Vec<usize> =
            std::iter::once(obs_dim + act_dim).chain(config.hidden.iter().copied()).chain([1]).collect();
        let q = Mlp::new(&sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng)?;
        let reward_sizes: Vec<usize> = match config.reward_inputs {
            RewardInputs::StateAction => sizes,
            RewardInputs::State | RewardInputs::NextState => {
                std::iter::once(obs_dim).chain(sizes[1..].iter().copied()).collect()
            }
        };
        let reward = Mlp::new(&reward_sizes, Activation::Relu, Activation::Identity, Init::XavierUniform, &mut rng)?;
        Ok(BiCqlLearner {
            q_target: q.clone(),
            q_grads: q.zero_grads(),
            reward_grads: reward.zero_grads(),
            q,
            reward,
            state: LearnerState {
                q_adam: Adam::new(AdamConfig { lr: config.q_lr, ..AdamConfig::default() }),
                reward_adam: Adam::new(AdamConfig { lr: config.reward_lr, ..AdamConfig::default() }),
                alpha_adam: Adam::new(AdamConfig {
                    lr: config.adaptive_alpha.map_or(1e-3, |a| a.lr),
                    ..AdamConfig::default()
                }),
                log_alpha: (config.alpha.max(1e-12)).ln() as f32,
                q_steps_done: 0,
            },
            config: config.clone(),
            obs_dim,
            obs_std: vec![1.0; obs_dim],
            tapes: Tapes::default(),
            log_q: Vec::new(),
        })
    }

    /// Sets each observation dimension's std on D, the unit of the contrast's and the gradient
    /// penalty's state perturbations (a dimension constant on D counts as 1).
    pub fn set_observation_std(&mut self, data: &Dataset) {
        self.obs_std = StateNormaliser::fit(data).std;
    }

    /// The current conservative weight α.
    pub fn alpha(&self) -> f64 {
        if self.config.alpha == 0.0 && self.config.adaptive_alpha.is_none() {
            0.0
        } else {
            (self.state.log_alpha as f64).exp()
        }
    }

    /// GEMM flops of one critic step and of one reward step at the configured batch and M.
    pub fn step_flops(&self) -> (f64, f64) {
        let (b, m) = (self.config.batch_size, self.config.num_samples);
        let q = &self.q;
        let critic = q.forward_flops(b) + q.backward_flops(b, InputGrad::Skip)
            + q.forward_flops(b * m) + q.backward_flops(b * m, InputGrad::Skip)
            + q.forward_flops(b * m) // target on s'
            + self.reward.forward_flops(b);
        let with_alternatives = b * (1 + self.config.reward_alternatives);
        let with_negatives = with_alternatives + b * self.config.contrast.map_or(0, |c| c.negatives());
        let reward = q.forward_flops(with_alternatives)
            + q.forward_flops(b * m)
            + self.reward.forward_flops(with_negatives)
            + self.reward.backward_flops(with_negatives, InputGrad::Skip);
        // The gradient penalty: a forward pass at the interpolates, its input gradient, and the
        // tangent's two GEMMs per layer (as many flops as two forward passes).
        let penalty = self
            .config
            .reward_gradient_penalty
            .map_or(0.0, |_| 3.0 * self.reward.forward_flops(b) + self.reward.input_grad_flops(b));
        (critic, reward + penalty)
    }

    /// V̂ of each column of `states` under `critic`, with `m` fresh proposal actions per state
    /// (`centres`: the proposal's centre action per state).
    fn soft_value(
        &mut self,
        critic: Critic,
        states: &DMatrix<f32>,
        centres: &DMatrix<f32>,
        m: usize,
        rng: &mut ChaCha8Rng,
    ) -> DMatrix<f32> {
        let (net, tape) = match critic {
            Critic::Online => (&self.q, &mut self.tapes.q_sampled),
            Critic::Target => (&self.q_target, &mut self.tapes.q_target),
        };
        let input = net.input_mut(tape, states.ncols() * m);
        self.config.proposal.fill_inputs(states, centres, m, rng, input, &mut self.log_q);
        let q = net.forward_tape(tape);
        soft_value::estimate(q, m, &self.log_q, self.config.temperature as f32, None)
    }

    /// One lower-level step: Adam on ½ mean (Q − y)² + α mean (V̂(s) − Q).
    ///
    /// The pool's other workers wait for its joins spinning, not parked ([`keep_workers_awake`]).
    pub(crate) fn q_step(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> Result<QStepStats, NnError> {
        keep_workers_awake(|| self.q_step_awake(batch, rng))
    }

    fn q_step_awake(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> Result<QStepStats, NnError> {
        let (o, m, n) = (self.obs_dim, self.config.num_samples, batch.state_actions.ncols());
        let (tau, gamma, alpha) = (self.config.temperature as f32, self.config.gamma as f32, self.alpha() as f32);
        let inv_n = 1.0 / n as f32;

        // y = r_θ(s, a) + γ (1 − d) V̂_φ̄(s'); with a bounded reward, V̂_φ̄(s') clipped to the values
        // such rewards can sum to, [−R, R]/(1 − γ).
        let rewards = self.rewards(&batch.state_actions, &batch.next_obs);
        let mut next_value = self.soft_value(Critic::Target, &batch.next_obs, &batch.next_actions, m, rng);
        if let Some(bound) = self.config.reward_bound {
            let limit = (bound / (1.0 - self.config.gamma)) as f32;
            next_value.apply(|v| *v = v.clamp(-limit, limit));
        }
        let targets = DMatrix::from_fn(1, n, |_, j| rewards[j] + gamma * batch.not_done[j] * next_value[j]);

        // Q on the data and on M proposal actions per state; V̂_φ(s) and its weights.
        let (states, actions) = (batch.states(o), batch.actions(o));
        let input = self.q.input_mut(&mut self.tapes.q_sampled, n * m);
        self.config.proposal.fill_inputs(&states, &actions, m, rng, input, &mut self.log_q);
        let q_sampled = self.q.forward_tape(&mut self.tapes.q_sampled);
        let mut weights = DMatrix::zeros(1, n * m);
        let value = soft_value::estimate(q_sampled, m, &self.log_q, tau, Some(&mut weights));
        let q_data = self.q.forward(&batch.state_actions, &mut self.tapes.q_data).clone();

        // dL/dQ(s, a) = (Q − y)/n − α/n;  dL/dQ(s, a_i) = α w_i / n.
        let d_data = DMatrix::from_fn(1, n, |_, j| (q_data[j] - targets[j]) * inv_n - alpha * inv_n);
        self.q.backward(&mut self.tapes.q_data, &d_data, &mut self.q_grads, GradMode::Overwrite, InputGrad::Skip);
        let d_sampled = weights * (alpha * inv_n);
        self.q.backward(
            &mut self.tapes.q_sampled,
            &d_sampled,
            &mut self.q_grads,
            GradMode::Accumulate,
            InputGrad::Skip,
        );
        self.state.q_adam.step_mlp(&mut self.q, &self.q_grads)?;

        let gap = (0..n).map(|j| (value[j] - q_data[j]) as f64).sum::<f64>() / n as f64;
        if let Some(adaptive) = self.config.adaptive_alpha {
            // max over α ≥ 0 of α (gap − target): log α rises while the gap is above target.
            let grad = [-(gap - adaptive.target_gap) as f32];
            self.state.alpha_adam.step([std::slice::from_mut(&mut self.state.log_alpha)], [grad.as_slice()])?;
        }
        self.state.q_steps_done += 1;
        match self.config.target_update {
            TargetUpdate::Periodic { every } => {
                if self.state.q_steps_done.is_multiple_of(every as u64) {
                    self.q_target = self.q.clone();
                }
            }
            TargetUpdate::Polyak { tau } => soft_update(&mut self.q_target, &self.q, tau as f32),
        }
        Ok(QStepStats {
            bellman_error: (0..n).map(|j| 0.5 * ((q_data[j] - targets[j]) as f64).powi(2)).sum::<f64>() / n as f64,
            cql_gap: gap,
            q_scale: q_data.iter().map(|q| q.abs() as f64).sum::<f64>() / n as f64,
        })
    }

    /// One upper-level step: Adam on mean (r_θ(s, a) − (Q(s, a) − γ (1 − d) V̂_φ(s')))², or with
    /// [`RewardTarget::SoftAdvantage`] on mean (r_θ(s, a) − (Q(s, a) − V̂_φ(s)))².
    ///
    /// With `reward_alternatives = K > 0`, each (s, a, s') also regresses r_θ(s, ã) for K actions
    /// ã drawn uniformly from the box onto Q(s, ã) − γ (1 − d) V̂(s'): the paper's "lower rewards
    /// for alternatives" made explicit, with the data's s' standing in for the unknown next state
    /// of ã. Without it r_θ is fitted only at the data's actions and extrapolates freely.
    ///
    /// The pool's other workers wait for its joins spinning, not parked ([`keep_workers_awake`]).
    pub(crate) fn reward_step(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> Result<f64, NnError> {
        self.reward_step_with(batch, None, rng)
    }

    /// [`BiCqlLearner::reward_step`] with the contrast's negatives from D's non-expert part:
    /// `data_negatives` holds their state-action columns (`contrast.data_negatives` per
    /// transition of the batch), appended after the negatives the step makes itself.
    pub(crate) fn reward_step_with(
        &mut self,
        batch: &Batch,
        data_negatives: Option<&DMatrix<f32>>,
        rng: &mut ChaCha8Rng,
    ) -> Result<f64, NnError> {
        keep_workers_awake(|| self.reward_step_awake(batch, data_negatives, rng))
    }

    fn reward_step_awake(
        &mut self,
        batch: &Batch,
        data_negatives: Option<&DMatrix<f32>>,
        rng: &mut ChaCha8Rng,
    ) -> Result<f64, NnError> {
        let (m, n, k) = (self.config.num_samples, batch.state_actions.ncols(), self.config.reward_alternatives);
        let (o, d) = (self.obs_dim, batch.state_actions.nrows() - self.obs_dim);
        let gamma = self.config.gamma as f32;
        // The value part of the target, per transition: γ (1 − d) V̂(s') or V̂(s).
        let value_term = match self.config.reward_target {
            RewardTarget::InverseBellman => {
                let next_value = self.soft_value(Critic::Online, &batch.next_obs, &batch.next_actions, m, rng);
                DMatrix::from_fn(1, n, |_, j| gamma * batch.not_done[j] * next_value[j])
            }
            RewardTarget::SoftAdvantage => self.soft_value(Critic::Online, &batch.states(o), &batch.actions(o), m, rng),
        };
        // Columns 0..n: the data; then K alternatives per transition, transition-major; then the
        // contrast's negatives, transition-major (uniform actions first, then perturbed states);
        // then the negatives from D's non-expert part, as given.
        let regressed = n * (1 + k);
        let contrast = self.config.contrast;
        let (action_negatives, state_negatives) = contrast.map_or((0, 0), |c| (c.action_negatives, c.state_negatives));
        let per_transition = action_negatives + state_negatives;
        let made = regressed + n * per_transition;
        let from_data = data_negatives.map_or(0, |x| x.ncols());
        let mut inputs = DMatrix::zeros(o + d, made + from_data);
        if let Some(x) = data_negatives {
            inputs.columns_mut(made, from_data).copy_from(x);
        }
        inputs.columns_mut(0, n).copy_from(&batch.state_actions);
        for j in 0..n {
            for i in 0..k {
                let mut column = inputs.column_mut(n + j * k + i);
                column.rows_mut(0, o).copy_from(&batch.state_actions.column(j).rows(0, o));
                for a in 0..d {
                    column[o + a] = rng.gen::<f32>() * 2.0 - 1.0;
                }
            }
        }
        if let Some(c) = contrast {
            let sigma = c.state_noise as f32;
            for j in 0..n {
                for i in 0..per_transition {
                    let mut column = inputs.column_mut(regressed + j * per_transition + i);
                    column.copy_from(&batch.state_actions.column(j));
                    if i < action_negatives {
                        for a in 0..d {
                            column[o + a] = rng.gen::<f32>() * 2.0 - 1.0;
                        }
                    } else {
                        for s in 0..o {
                            column[s] += self.obs_std[s] * sigma * rng.sample::<f32, _>(rand_distr::StandardNormal);
                        }
                    }
                }
            }
        }
        let q_values = if per_transition + from_data == 0 {
            self.q.forward(&inputs, &mut self.tapes.q_data).clone()
        } else {
            self.q.forward(&inputs.columns(0, regressed).into_owned(), &mut self.tapes.q_data).clone()
        };
        // (A reward of one state has no alternatives or negatives: `inputs` is the batch.)
        let reward_inputs = self.config.reward_inputs.of(o, &inputs, &batch.next_obs);
        let f = self.reward.forward(&reward_inputs, &mut self.tapes.reward);
        let r = match self.config.reward_bound {
            None => f.clone(),
            Some(bound) => BoundedMlp::bound_values(f.clone(), bound as f32),
        };
        let targets: Vec<f32> = (0..regressed)
            .map(|c| {
                let j = if c < n { c } else { (c - n) / k };
                q_values[c] - value_term[j]
            })
            .collect();
        let extra = ExtraTerms { contrast: contrast.as_ref(), centring: self.config.reward_centring.as_ref() };
        let (mut loss, mut grad) = reward_loss(r.as_slice(), &targets, n, extra);
        if let Some(bound) = self.config.reward_bound {
            // dr/df = 1 − tanh²(f/R) = 1 − (r/R)².
            let bound = bound as f32;
            for (g, r) in grad.iter_mut().zip(r.iter()) {
                *g *= 1.0 - (r / bound).powi(2);
            }
        }
        let d_r = DMatrix::from_row_slice(1, grad.len(), &grad);
        self.reward.backward(
            &mut self.tapes.reward,
            &d_r,
            &mut self.reward_grads,
            GradMode::Overwrite,
            InputGrad::Skip,
        );
        if let Some(penalty) = self.config.reward_gradient_penalty {
            // One interpolate per transition between it and a negative off the data (its state
            // perturbed, a uniform action); the penalty's dP/dθ is added to the regression's.
            let sigma = penalty.state_noise as f32;
            let input = self.reward.input_mut(&mut self.tapes.penalty, n);
            for j in 0..n {
                let eps: f32 = rng.gen();
                let data = batch.state_actions.column(j);
                let mut column = input.column_mut(j);
                for s in 0..o {
                    let negative = data[s] + self.obs_std[s] * sigma * rng.sample::<f32, _>(rand_distr::StandardNormal);
                    column[s] = eps * data[s] + (1.0 - eps) * negative;
                }
                for a in o..o + d {
                    let negative = rng.gen::<f32>() * 2.0 - 1.0;
                    column[a] = eps * data[a] + (1.0 - eps) * negative;
                }
            }
            self.reward.forward_tape(&mut self.tapes.penalty);
            let (p, _) = self.reward.input_gradient_penalty_above(
                &mut self.tapes.penalty,
                &mut self.reward_grads,
                penalty.weight as f32,
                penalty.max_norm,
            )?;
            loss += p;
        }
        self.state.reward_adam.step_mlp(&mut self.reward, &self.reward_grads)?;
        Ok(loss)
    }

    /// r_θ of the transitions `state_actions` (`(obs + act) × n`) → `next_obs` (`obs × n`; read
    /// only by a reward of s'), bounded when the configuration says so.
    pub fn rewards(&mut self, state_actions: &DMatrix<f32>, next_obs: &DMatrix<f32>) -> DMatrix<f32> {
        let inputs = self.config.reward_inputs.of(self.obs_dim, state_actions, next_obs);
        let f = self.reward.forward(&inputs, &mut self.tapes.reward).clone();
        match self.config.reward_bound {
            None => f,
            Some(bound) => BoundedMlp::bound_values(f, bound as f32),
        }
    }

    fn is_finite(&self) -> bool {
        [&self.q, &self.q_target, &self.reward].iter().all(|net| net.params().all(|p| p.iter().all(|x| x.is_finite())))
    }

    fn named_tensors(&self) -> Vec<NamedTensor> {
        let mut out = with_prefix("q", self.q.named_tensors());
        out.extend(with_prefix("q_target", self.q_target.named_tensors()));
        out.extend(with_prefix("reward", self.reward.named_tensors()));
        out
    }

    /// Takes a checkpoint's networks and optimiser state.
    fn restore(&mut self, tensors: &[NamedTensor], state: LearnerState) -> Result<(), NnError> {
        self.q.load_named_tensors(&strip_prefix("q", tensors))?;
        self.q_target.load_named_tensors(&strip_prefix("q_target", tensors))?;
        self.reward.load_named_tensors(&strip_prefix("reward", tensors))?;
        self.state = state;
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Diagnostics
// ---------------------------------------------------------------------------------------------

fn diagnostics(
    learner: &mut BiCqlLearner,
    data: &Dataset,
    splits: &Splits,
    previous_probe: &mut Option<Vec<f64>>,
    rng: &mut ChaCha8Rng,
) -> IterationStats {
    let tau = learner.config.temperature;
    let o = learner.obs_dim;
    let expert_rows = sample_rows(&splits.train_expert, 1024.min(splits.train_expert.len()).max(1), rng);
    let expert = batch_of(data, &expert_rows);
    let (states, actions) = (expert.states(o), expert.actions(o));
    let q = learner.q.forward(&expert.state_actions, &mut learner.tapes.q_data).clone();
    let v = learner.soft_value(Critic::Online, &states, &actions, learner.config.num_samples, rng);
    let expert_log_likelihood = (0..q.len()).map(|j| (q[j] - v[j]) as f64 / tau).sum::<f64>() / q.len() as f64;
    let few = states.columns(0, states.ncols().min(64)).into_owned();
    let few_actions = actions.columns(0, actions.ncols().min(64)).into_owned();
    let value_at = |l: &mut BiCqlLearner, m: usize, rng: &mut ChaCha8Rng| {
        let v = l.soft_value(Critic::Online, &few, &few_actions, m, rng);
        v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64
    };
    let (m10, m50, m500) = (value_at(learner, 10, rng), value_at(learner, 50, rng), value_at(learner, 500, rng));
    let held_expert: Vec<usize> = splits.held_out.iter().copied().filter(|&i| data.is_expert[i]).take(512).collect();
    let held_out_log_likelihood = (!held_expert.is_empty()).then(|| {
        let held = batch_of(data, &held_expert);
        let q = learner.q.forward(&held.state_actions, &mut learner.tapes.q_data).clone();
        let v = learner.soft_value(Critic::Online, &held.states(o), &held.actions(o), 500, rng);
        (0..q.len()).map(|j| (q[j] - v[j]) as f64 / tau).sum::<f64>() / q.len() as f64
    });

    let probe = batch_of(data, &splits.probe);
    let probe_r: Vec<f64> = learner.rewards(&probe.state_actions, &probe.next_obs).iter().map(|&x| x as f64).collect();
    let reward_change = previous_probe
        .as_ref()
        .map(|prev| prev.iter().zip(&probe_r).map(|(a, b)| (a - b).abs()).sum::<f64>() / probe_r.len() as f64);
    let (mut on_expert, mut on_other) = (vec![], vec![]);
    for (k, &i) in splits.probe.iter().enumerate() {
        if data.is_expert[i] {
            on_expert.push(probe_r[k])
        } else {
            on_other.push(probe_r[k])
        }
    }
    *previous_probe = Some(probe_r);
    let (reward_mean_expert, reward_std_expert) = mean_std(&on_expert);
    let (reward_mean_other, reward_std_other) = match on_other.is_empty() {
        true => (None, None),
        false => {
            let (m, s) = mean_std(&on_other);
            (Some(m), Some(s))
        }
    };
    let (pearson_true_reward, spearman_true_reward) = if splits.held_out.len() >= 3 {
        let held = batch_of(data, &splits.held_out);
        let r: Vec<f64> = learner.rewards(&held.state_actions, &held.next_obs).iter().map(|&x| x as f64).collect();
        let truth: Vec<f64> = splits.held_out.iter().map(|&i| data.rewards[i] as f64).collect();
        (Some(pearson(&r, &truth)).filter(|v| v.is_finite()), Some(spearman(&r, &truth)).filter(|v| v.is_finite()))
    } else {
        (None, None)
    };
    IterationStats {
        expert_log_likelihood,
        reward_change,
        reward_mean_expert,
        reward_std_expert,
        reward_mean_other,
        reward_std_other,
        pearson_true_reward,
        spearman_true_reward,
        alpha: learner.alpha(),
        soft_value_m10: m10,
        soft_value_m50: m50,
        soft_value_m500: m500,
        held_out_log_likelihood,
        ..IterationStats::default()
    }
}

// ---------------------------------------------------------------------------------------------
// The outer loop
// ---------------------------------------------------------------------------------------------

/// How [`learn`] is to run.
#[derive(Debug, Clone, Default)]
pub struct LearnOptions {
    /// Continue from the latest checkpoint in the output folder.
    pub resume: bool,
    /// Stop (as if killed) after this outer iteration, having written its checkpoint.
    pub stop_at: Option<usize>,
}

/// BiCQL-ML's checkpoints (a resume may change only the number of outer iterations).
const CHECKPOINT: CheckpointKind<BiCqlConfig> = CheckpointKind {
    learner: "BiCQL-ML",
    format: 1,
    may_change: "outer_iterations",
    adopt: |saved, now| saved.outer_iterations = now.outer_iterations,
};

/// What of the outer loop a checkpoint holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LoopState {
    /// Outer iterations completed.
    iteration: usize,
    rng: ChaCha8Rng,
    previous_probe: Option<Vec<f64>>,
    history: Vec<IterationStats>,
    /// The iteration [`RewardSelection`] chooses so far, and whether the loop has stopped early.
    #[serde(default)]
    selected: usize,
    #[serde(default)]
    stopped_early: bool,
}

/// What a finished (or stopped) run reports.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearnSummary {
    /// Outer iterations completed, those before a resume included.
    pub iterations: usize,
    /// Whether the run reached `outer_iterations` or stopped early by its
    /// [`RewardSelection`] (false: stopped at [`LearnOptions::stop_at`], with no `reward/`).
    pub finished: bool,
    /// Every completed outer iteration's statistics, in order.
    pub history: Vec<IterationStats>,
    /// The outer iteration whose reward is the result ([`BiCqlConfig::reward_selection`]).
    #[serde(default)]
    pub selected_iteration: usize,
    /// Where the reward was written (when finished).
    pub reward_dir: Option<PathBuf>,
}

const ITERATION_HEADER: &str = "iteration,expert_log_likelihood,reward_change,reward_mean_expert,reward_std_expert,\
reward_mean_other,reward_std_other,pearson_true_reward,spearman_true_reward,bellman_error,cql_gap,q_scale,alpha,\
soft_value_m10,soft_value_m50,soft_value_m500,reward_loss,held_out_log_likelihood";

/// `scripted_check.csv`: per outer iteration, the demonstrations' learned return, each scripted
/// set's, and the smallest margin with its set.
fn scripted_check_csv(history: &[IterationStats]) -> String {
    let mut text = String::new();
    for s in history {
        let Some(c) = &s.scripted_check else { continue };
        if text.is_empty() {
            text = String::from("iteration,demonstrations_learned_return");
            for (name, _, _) in &c.sets {
                text.push_str(&format!(",{name}_learned_return"));
            }
            text.push_str(",min_margin,worst_set\n");
        }
        text.push_str(&format!("{},{}", s.iteration, c.demonstrations_learned_return));
        for (_, mean, _) in &c.sets {
            text.push_str(&format!(",{mean}"));
        }
        text.push_str(&format!(",{},{}\n", c.min_margin, c.worst_set));
    }
    text
}

fn csv_row(s: &IterationStats) -> String {
    [
        Some(s.iteration as f64),
        Some(s.expert_log_likelihood),
        s.reward_change,
        Some(s.reward_mean_expert),
        Some(s.reward_std_expert),
        s.reward_mean_other,
        s.reward_std_other,
        s.pearson_true_reward,
        s.spearman_true_reward,
        Some(s.bellman_error),
        Some(s.cql_gap),
        Some(s.q_scale),
        Some(s.alpha),
        Some(s.soft_value_m10),
        Some(s.soft_value_m50),
        Some(s.soft_value_m500),
        s.reward_loss,
        s.held_out_log_likelihood,
    ]
    .iter()
    .map(|v| v.map_or(String::new(), |v| v.to_string()))
    .collect::<Vec<_>>()
    .join(",")
}

/// Learns a reward from `data` with BiCQL-ML, writing to `out`:
/// `config.json`, `iterations.csv` (one [`IterationStats`] row per outer iteration),
/// `rewards/iteration_NNN/` (each iteration's reward, loadable as a [`RewardModel`]),
/// `checkpoints/` (one per outer iteration; `--resume` continues from it), and at the end
/// `reward/` (the [`RewardModel`]) and `q/` (the critic). `task` (when known) is named in
/// `config.json` and the reward's card, and checked against the data's sizes by the loaders.
pub fn learn(
    data: &Dataset,
    task: Option<Task>,
    config: &BiCqlConfig,
    out: &Path,
    options: &LearnOptions,
    progress: &mut dyn FnMut(&IterationStats),
) -> Result<LearnSummary, BiCqlError> {
    config.validate()?;
    let scripted = match (config.reward_selection, task) {
        (RewardSelection::AuditedHeldOutLikelihood { episodes, scaling, .. }, Some(task)) => {
            // What the check needs, before any training: demonstrations to pay and the task's simulator.
            if crate::audit::demonstration_episodes(data).is_empty() {
                return Err(BiCqlError::Data(
                    "reward_selection: audited_held_out_likelihood pays the demonstrations, and the dataset marks \
                     no expert episode"
                        .into(),
                ));
            }
            task.make().map_err(crate::audit::AuditError::from)?;
            Some((task, scaling, crate::audit::AuditOptions { episodes, ..Default::default() }))
        }
        (RewardSelection::AuditedHeldOutLikelihood { .. }, None) => {
            return Err(BiCqlError::Config(
                "reward_selection: audited_held_out_likelihood runs scripted behaviours in the task's simulator; \
                 name the task (--task, or a dataset whose metadata names it)"
                    .into(),
            ))
        }
        _ => None,
    };
    let task_name = task.map(|t| t.name());
    let splits = splits(data, config)?;
    let description = serde_json::json!({"algorithm": "BiCQL-ML", "task": task_name, "transitions": data.len(),
        "expert_transitions": data.is_expert.iter().filter(|&&e| e).count(), "config": config});
    let (folder, start): (_, Start<LearnerState, LoopState>) =
        RunFolder::open(out, options.resume, CHECKPOINT, config, &description)?;
    // With input_normalisation the networks learn on standardised states; the support, the
    // shaping and the saved reward's statistics stay on the raw data.
    let normaliser = config.input_normalisation.then(|| StateNormaliser::fit(data));
    let standardised = normaliser.as_ref().map(|n| n.apply(data));
    let raw = data;
    let data = standardised.as_ref().unwrap_or(raw);
    let mut learner = BiCqlLearner::new(data.obs_dim, data.act_dim, config)?;
    if config.contrast.is_some() || config.reward_gradient_penalty.is_some() {
        learner.set_observation_std(data);
    }
    let resumed = matches!(start, Start::Resume(_));
    let mut state = match start {
        Start::Resume(saved) => {
            let refuse = |e: NnError| BiCqlError::Resume { dir: saved.dir.clone(), why: e.to_string() };
            learner.restore(&saved.tensors, saved.learner).map_err(refuse)?;
            let state = saved.state;
            if state.history.len() != state.iteration || state.selected > state.iteration {
                return Err(BiCqlError::Resume {
                    dir: saved.dir.clone(),
                    why: format!(
                        "its state.json is damaged: `iteration` {} with {} rows of `history` and `selected` {}; \
                         delete the run's checkpoints/ to start again",
                        state.iteration,
                        state.history.len(),
                        state.selected
                    ),
                });
            }
            // Rewrite the logs from the checkpoint's history (rows after it were lost with the kill).
            let mut text = format!("{ITERATION_HEADER}\n");
            for s in &state.history {
                text.push_str(&csv_row(s));
                text.push('\n');
            }
            store::write_atomic(&out.join("iterations.csv"), text.as_bytes())?;
            if scripted.is_some() {
                store::write_atomic(&out.join("scripted_check.csv"), scripted_check_csv(&state.history).as_bytes())?;
            }
            state
        }
        Start::Fresh => {
            store::write_atomic(&out.join("iterations.csv"), format!("{ITERATION_HEADER}\n").as_bytes())?;
            LoopState {
                iteration: 0,
                rng: ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(1)),
                previous_probe: None,
                history: vec![],
                selected: 0,
                stopped_early: false,
            }
        }
    };

    // The demonstrations' support, fitted once (distances only: no randomness, no training).
    let support = match config.support_gate {
        None => None,
        Some(gate) => {
            Some(RewardModel::demonstration_support(raw, gate.features, gate.width, gate.episode_mass()).ok_or_else(
                || {
                    BiCqlError::Data(
                        "support_gate: fewer than two distinct expert transitions to fit a support to".into(),
                    )
                },
            )?)
        }
    };
    let shaping = match config.potential_shaping {
        None => None,
        Some(c) => Some(
            RewardModel::demonstration_shaping(raw, c.scale, c.width)
                .map_err(|e| BiCqlError::Config(format!("potential_shaping: {e}")))?
                .ok_or_else(|| {
                    BiCqlError::Data(
                        "potential_shaping: fewer than two distinct expert transitions to fit its states to".into(),
                    )
                })?,
        ),
    };
    let reward_rows = match config.reward_data {
        RewardData::Expert => &splits.train_expert,
        RewardData::All => &splits.train,
    };
    let events = EventLog::open(out, resumed.then_some(state.iteration as u64)).map_err(StoreError::from)?;
    let stop = options.stop_at.unwrap_or(config.outer_iterations).min(config.outer_iterations);
    while state.iteration < stop && !state.stopped_early {
        let rng = &mut state.rng;
        // The workers stay awake between steps too: a batch is gathered serially in between.
        let (q_stats, reward_loss) = keep_workers_awake(|| -> Result<_, NnError> {
            let mut q_stats = QStepStats::default();
            for _ in 0..config.q_steps {
                let batch = batch_of(data, &sample_rows(&splits.train, config.batch_size, rng));
                q_stats = learner.q_step(&batch, rng)?;
            }
            let mut reward_loss = None;
            let data_negatives = config.contrast.map_or(0, |c| c.data_negatives);
            for _ in 0..config.reward_steps {
                let batch = batch_of(data, &sample_rows(reward_rows, config.batch_size, rng));
                let negatives = (data_negatives > 0).then(|| {
                    let rows = sample_rows(&splits.train_other, config.batch_size * data_negatives, rng);
                    data.state_actions(&rows)
                });
                reward_loss = Some(learner.reward_step_with(&batch, negatives.as_ref(), rng)?);
            }
            Ok((q_stats, reward_loss))
        })?;
        state.iteration += 1;
        let mut stats = diagnostics(&mut learner, data, &splits, &mut state.previous_probe, &mut state.rng);
        stats.iteration = state.iteration;
        stats.bellman_error = q_stats.bellman_error;
        stats.cql_gap = q_stats.cql_gap;
        stats.q_scale = q_stats.q_scale;
        stats.reward_loss = reward_loss;
        let checks = [
            ("the Bellman error", stats.bellman_error),
            ("the conservative gap", stats.cql_gap),
            ("the Q scale", stats.q_scale),
            ("the expert log-likelihood", stats.expert_log_likelihood),
            ("the reward loss", stats.reward_loss.unwrap_or(0.0)),
        ];
        if let Some((what, _)) = checks.iter().find(|(_, v)| !v.is_finite()) {
            return Err(diverged(&folder, state.iteration, what));
        }
        if !learner.is_finite() {
            return Err(diverged(&folder, state.iteration, "a network weight"));
        }
        let model = reward_model(&learner, raw, task_name, config, normaliser.as_ref(), &support, &shaping);
        if let Some((task, scaling, options)) = &scripted {
            // Simulator episodes and forward passes only: the learner's random stream is not touched.
            let check = crate::audit::scripted_check(*task, &model.clone().scaled(*scaling), raw, options)?;
            stats.scripted_check = Some(check);
        }
        store::append_line(&out.join("iterations.csv"), Some(ITERATION_HEADER), &csv_row(&stats))?;
        let row = serde_json::to_value(&stats).unwrap_or(serde_json::Value::Null);
        events.json_scalars(state.iteration as u64, "irl", &row).map_err(StoreError::from)?;
        state.history.push(stats.clone());
        if scripted.is_some() {
            store::write_atomic(&out.join("scripted_check.csv"), scripted_check_csv(&state.history).as_bytes())?;
        }
        // Every iteration's reward, for choosing or ablating the outer loop's length afterwards
        // (written before the checkpoint: a kill in between redoes the iteration identically).
        model.save(&out.join("rewards").join(format!("iteration_{:03}", state.iteration)))?;
        match config.reward_selection {
            RewardSelection::Last => state.selected = state.iteration,
            RewardSelection::BestHeldOutLikelihood { patience }
            | RewardSelection::AuditedHeldOutLikelihood { patience, .. } => {
                if config.reward_selection.choose(&state.history) == state.iteration {
                    state.selected = state.iteration;
                    store::save_tensors(
                        &out.join("rewards").join(format!("iteration_{:03}", state.iteration)).join("q.safetensors"),
                        &with_prefix("q", saved_critic(&learner, normaliser.as_ref()).named_tensors()),
                        &BTreeMap::from([("format".to_string(), "bicql critic".to_string())]),
                    )?;
                }
                state.stopped_early = state.iteration - state.selected >= patience;
            }
        }
        folder.save(state.iteration as u64, &learner.named_tensors(), &learner.state, &state)?;
        progress(&stats);
    }

    let finished = state.iteration >= config.outer_iterations || state.stopped_early;
    let reward_dir = if finished {
        let dir = out.join("reward");
        let q_meta = BTreeMap::from([("format".to_string(), "bicql critic".to_string())]);
        let q_path = out.join("q").join("q.safetensors");
        if state.selected == state.iteration {
            reward_model(&learner, raw, task_name, config, normaliser.as_ref(), &support, &shaping).save(&dir)?;
            store::save_tensors(
                &q_path,
                &with_prefix("q", saved_critic(&learner, normaliser.as_ref()).named_tensors()),
                &q_meta,
            )?;
        } else {
            // An earlier iteration's reward and critic, as kept when it was the best.
            let chosen = out.join("rewards").join(format!("iteration_{:03}", state.selected));
            RewardModel::load(&chosen).map_err(|e| BiCqlError::Data(e.to_string()))?.save(&dir)?;
            let (tensors, _) = store::load_tensors(&chosen.join("q.safetensors"))?;
            store::save_tensors(&q_path, &tensors, &q_meta)?;
        }
        Some(dir)
    } else {
        None
    };
    Ok(LearnSummary {
        iterations: state.iteration,
        finished,
        history: state.history,
        selected_iteration: state.selected,
        reward_dir,
    })
}

/// The learner's current reward as a saved-reward model, its statistics measured on `data`,
/// gated by `support` and shaped by `shaping` when the configuration asks for them.
fn reward_model(
    learner: &BiCqlLearner,
    data: &Dataset,
    task: Option<&str>,
    config: &BiCqlConfig,
    normaliser: Option<&StateNormaliser>,
    support: &Option<Support>,
    shaping: &Option<PotentialShaping>,
) -> RewardModel {
    let json = serde_json::to_value(config).expect("a configuration serialises");
    let net = normaliser.map_or_else(|| learner.reward.clone(), |n| n.fold(&learner.reward));
    let nets = match (config.reward_inputs.state_input(), config.reward_bound) {
        (Some(of), _) => RewardNets::StateMlp(StateMlp { net, of }),
        (None, None) => RewardNets::Mlp(net),
        (None, Some(bound)) => RewardNets::BoundedMlp(BoundedMlp { net, bound: bound as f32 }),
    };
    RewardModel::fitted_nets(nets, task, json, data).with_support(support.clone()).with_shaping(shaping.clone())
}

/// The critic as saved (`q.safetensors`): on raw states, its input standardisation folded in.
fn saved_critic(learner: &BiCqlLearner, normaliser: Option<&StateNormaliser>) -> Mlp {
    normaliser.map_or_else(|| learner.q.clone(), |n| n.fold(&learner.q))
}

fn diverged(folder: &RunFolder<BiCqlConfig>, iteration: usize, what: &str) -> BiCqlError {
    let checkpoint = match folder.latest_checkpoint() {
        Ok(Some(p)) => p.display().to_string(),
        _ => "none (no iteration had finished)".into(),
    };
    BiCqlError::Diverged { iteration, what: what.into(), checkpoint }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn random_batch(o: usize, a: usize, n: usize, rng: &mut ChaCha8Rng) -> Batch {
        let mut uniform = |rows: usize| DMatrix::from_fn(rows, n, |_, _| rng.gen_range(-1.0f32..1.0));
        let (state_actions, next_obs, next_actions) = (uniform(o + a), uniform(o), uniform(a));
        let not_done = DMatrix::from_fn(1, n, |_, j| if j % 4 == 0 { 0.0 } else { 1.0 });
        Batch { state_actions, next_obs, not_done, next_actions }
    }

    /// The reward step's loss is mean (r_θ − t)² before its update, with t the configured target computed here
    /// from the critic and the same proposal draws: Q(s, a) − γ (1 − d) V̂(s') or Q(s, a) − V̂(s). The
    /// advantage's does not depend on s' or d at all.
    #[test]
    fn the_reward_step_regresses_onto_its_configured_target() {
        let (o, a, n) = (5, 3, 16);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let batch = random_batch(o, a, n, &mut rng);
        for target in [RewardTarget::InverseBellman, RewardTarget::SoftAdvantage] {
            let config = BiCqlConfig { hidden: vec![16], reward_target: target, ..BiCqlConfig::default() };
            let mut learner = BiCqlLearner::new(o, a, &config).unwrap();
            let (m, gamma) = (config.num_samples, config.gamma as f32);
            let draws = ChaCha8Rng::seed_from_u64(17);
            let value = match target {
                RewardTarget::InverseBellman => {
                    let v =
                        learner.soft_value(Critic::Online, &batch.next_obs, &batch.next_actions, m, &mut draws.clone());
                    DMatrix::from_fn(1, n, |_, j| gamma * batch.not_done[j] * v[j])
                }
                RewardTarget::SoftAdvantage => {
                    learner.soft_value(Critic::Online, &batch.states(o), &batch.actions(o), m, &mut draws.clone())
                }
            };
            let q = learner.q.forward(&batch.state_actions, &mut learner.tapes.q_data).clone();
            let r = learner.rewards(&batch.state_actions, &batch.next_obs);
            let want = (0..n).map(|j| ((r[j] - (q[j] - value[j])) as f64).powi(2)).sum::<f64>() / n as f64;
            let got = learner.clone().reward_step(&batch, &mut draws.clone()).unwrap();
            assert!((got - want).abs() <= 1e-6 * want.max(1.0), "{target:?}: loss {got}, want {want}");

            // Another s' and other terminals: the advantage's loss is unchanged, the inverse Bellman one is not.
            let mut other = random_batch(o, a, n, &mut ChaCha8Rng::seed_from_u64(99));
            other.state_actions.copy_from(&batch.state_actions);
            other.not_done.fill(1.0);
            let moved = learner.clone().reward_step(&other, &mut draws.clone()).unwrap();
            match target {
                RewardTarget::SoftAdvantage => assert_eq!(moved, got),
                RewardTarget::InverseBellman => assert!((moved - got).abs() > 1e-6, "s' did not enter: {moved}"),
            }
        }
    }

    fn contrast(weight: f64, l2: f64) -> Contrast {
        Contrast { weight, l2, action_negatives: 2, state_negatives: 1, state_noise: 0.3, data_negatives: 0 }
    }

    /// The contrast's loss has the gradient it reports (central differences), and minimised over free values it
    /// puts every negative at −λ_c (|D_E| + |N|) / (2 λ_2 |N|) and each transition's r where
    /// 2 (r − t)/R − λ_c/n + 2 λ_2 r/(n + |N|) = 0 (R: the regressed columns, alternatives included); the
    /// alternatives stay at their targets.
    /// `reward_loss`'s gradient against central differences, column by column.
    fn assert_loss_gradient(r: &[f32], targets: &[f32], n: usize, extra: ExtraTerms) {
        let (_, grad) = reward_loss(r, targets, n, extra);
        for c in 0..r.len() {
            let h = 1e-2f32;
            let (mut up, mut down) = (r.to_vec(), r.to_vec());
            up[c] += h;
            down[c] -= h;
            let numeric =
                (reward_loss(&up, targets, n, extra).0 - reward_loss(&down, targets, n, extra).0) / (2.0 * h as f64);
            assert!((numeric - grad[c] as f64).abs() < 1e-3, "column {c}: {numeric} vs {}", grad[c]);
        }
    }

    #[test]
    fn the_contrast_loss_has_its_closed_form_minimum_and_its_gradient() {
        let (n, alternatives, negatives) = (4, 4, 6);
        let targets: Vec<f32> = (0..n + alternatives).map(|c| 0.5 * c as f32 - 1.0).collect();
        let k = contrast(0.8, 0.1);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let r: Vec<f32> = (0..n + alternatives + negatives).map(|_| rng.gen_range(-2.0f32..2.0)).collect();
        let extra = ExtraTerms { contrast: Some(&k), ..Default::default() };
        assert_loss_gradient(&r, &targets, n, extra);
        // Gradient descent on the values themselves.
        let mut x = r.clone();
        for _ in 0..20_000 {
            let (_, g) = reward_loss(&x, &targets, n, extra);
            for (v, g) in x.iter_mut().zip(&g) {
                *v -= 0.5 * g;
            }
        }
        let (w, l2, counted) = (k.weight, k.l2, (n + negatives) as f64);
        let negative = -w * counted / (2.0 * l2 * negatives as f64);
        for v in &x[n + alternatives..] {
            assert!((*v as f64 - negative).abs() < 1e-3, "negative at {v}, want {negative}");
        }
        for j in 0..n {
            let regressed = (n + alternatives) as f64;
            let want = (2.0 * targets[j] as f64 / regressed + w / n as f64) / (2.0 / regressed + 2.0 * l2 / counted);
            assert!((x[j] as f64 - want).abs() < 1e-3, "transition {j} at {}, want {want}", x[j]);
        }
        for c in n..n + alternatives {
            assert!((x[c] - targets[c]).abs() < 1e-3, "alternative {c} at {}, want its target", x[c]);
        }
        // Without a contrast: the regression alone, negatives (none here) untouched.
        let (plain, g) = reward_loss(&r[..n + alternatives], &targets, n, ExtraTerms::default());
        let want = (0..n + alternatives).map(|c| ((r[c] - targets[c]) as f64).powi(2)).sum::<f64>() / 8.0;
        assert!((plain - want).abs() < 1e-9 && g.len() == n + alternatives);
    }

    /// Trained with the contrast, r_θ at uniform actions of the batch's states falls well below r_θ at the data's
    /// actions; without it the regression alone leaves them close. A bad contrast is refused, naming its field.
    #[test]
    fn the_centring_term_has_its_closed_form_minimum_and_its_gradient() {
        // L = mean (r − t)² + λ (mean r − c₀)² on free values: every r_c = t_c − δ with
        // δ = λ (mean t − c₀) / (1 + λ), the level pulled toward c₀ and the differences kept.
        let n = 5;
        let targets: Vec<f32> = (0..n).map(|c| 1.5 + 0.7 * c as f32).collect();
        let centring = RewardCentring { weight: 3.0, level: -1.0 };
        let extra = ExtraTerms { centring: Some(&centring), ..Default::default() };
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let r: Vec<f32> = (0..n).map(|_| rng.gen_range(-2.0f32..2.0)).collect();
        assert_loss_gradient(&r, &targets, n, extra);
        let mean_target = targets.iter().map(|&t| t as f64).sum::<f64>() / n as f64;
        let delta = centring.weight * (mean_target - centring.level) / (1.0 + centring.weight);
        let minimum: Vec<f32> = targets.iter().map(|&t| (t as f64 - delta) as f32).collect();
        let (_, g) = reward_loss(&minimum, &targets, n, extra);
        assert!(g.iter().all(|g| g.abs() < 1e-5), "{g:?}");
        // Off: the regression's bits.
        let (plain, g_plain) = reward_loss(&r, &targets, n, ExtraTerms::default());
        let zero = RewardCentring { weight: 0.0, level: 0.0 };
        let (with_zero, g_zero) =
            reward_loss(&r, &targets, n, ExtraTerms { centring: Some(&zero), ..Default::default() });
        assert_eq!((plain, g_plain), (with_zero, g_zero));
        // Validated, and left out of config files when none.
        let bad =
            BiCqlConfig { reward_centring: Some(RewardCentring { weight: -1.0, level: 0.0 }), ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("reward_centring.weight"));
        let json = serde_json::to_string(&BiCqlConfig::default()).unwrap();
        assert!(!json.contains("centring") && !json.contains("input_normalisation"));
        let read: BiCqlConfig = serde_json::from_str(r#"{"reward_centring": {"weight": 0.5}}"#).unwrap();
        assert_eq!(read.reward_centring, Some(RewardCentring { weight: 0.5, level: 0.0 }));
    }

    #[test]
    fn the_contrast_lowers_the_reward_off_the_data_and_is_validated() {
        let (o, a, n) = (5, 3, 64);
        let batch = random_batch(o, a, n, &mut ChaCha8Rng::seed_from_u64(3));
        let off_data = {
            let mut x = batch.state_actions.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(8);
            for j in 0..n {
                for i in 0..a {
                    x[(o + i, j)] = rng.gen_range(-1.0f32..1.0);
                }
            }
            x
        };
        let gap = |contrast: Option<Contrast>| {
            let config = BiCqlConfig { hidden: vec![32, 32], contrast, reward_lr: 1e-3, ..BiCqlConfig::default() };
            let mut learner = BiCqlLearner::new(o, a, &config).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            for _ in 0..1500 {
                learner.reward_step(&batch, &mut rng).unwrap();
            }
            let on = learner.rewards(&batch.state_actions, &batch.next_obs).mean();
            let off = learner.rewards(&off_data, &batch.next_obs).mean();
            on - off
        };
        let (plain, contrasted) = (gap(None), gap(Some(contrast(1.0, 0.05))));
        assert!(contrasted > plain + 1.0, "data over uniform actions: {contrasted} with the contrast, {plain} without");
        for (bad, field) in [
            (Contrast { l2: 0.0, ..contrast(1.0, 0.1) }, "contrast.l2"),
            (Contrast { action_negatives: 0, state_negatives: 0, ..contrast(1.0, 0.1) }, "contrast.action_negatives"),
            (Contrast { weight: f64::NAN, ..contrast(1.0, 0.1) }, "contrast.weight"),
        ] {
            let err = BiCqlConfig { contrast: Some(bad), ..BiCqlConfig::default() }.validate().unwrap_err();
            assert!(err.to_string().contains(field), "{err}");
        }
    }

    #[test]
    fn the_occupancy_slack_is_read_validated_and_left_out_of_config_files_at_one() {
        let gated = Preset::Gated.apply(Some(Task::Walker2d), BiCqlConfig::default());
        let json = serde_json::to_value(&gated).unwrap();
        assert!(json["support_gate"].get("occupancy_slack").is_none(), "{json}");
        assert_eq!(gated.support_gate.unwrap().episode_mass(), Some(EPISODE_STEPS));
        let mut with_slack = json.clone();
        with_slack["support_gate"]["occupancy_slack"] = serde_json::json!(2.0);
        let read: BiCqlConfig = serde_json::from_value(with_slack).unwrap();
        assert_eq!(read.support_gate.unwrap().episode_mass(), Some(2 * EPISODE_STEPS));
        assert_eq!(serde_json::to_value(&read).unwrap()["support_gate"]["occupancy_slack"], 2.0);
        read.validate().unwrap();
        for bad in [0.5, f64::NAN, f64::INFINITY] {
            let gate = SupportGate { occupancy_slack: bad, ..gated.support_gate.unwrap() };
            let err = BiCqlConfig { support_gate: Some(gate), ..gated.clone() }.validate().unwrap_err();
            assert!(err.to_string().contains("support_gate.occupancy_slack"), "{err}");
        }
    }

    /// With `reward_bound` R the reward is R·tanh(f/R) everywhere the learner uses it: the reward step's loss
    /// is mean (R tanh(f/R) − t)², its gradient (here in the output layer's bias and one weight, against central
    /// differences of that loss, a contrast included) has the tanh's factor, the rewards stay within [−R, R], and
    /// the saved reward evaluates the same values.
    #[test]
    fn a_bounded_reward_is_bounded_in_its_loss_its_gradient_and_its_saved_form() {
        let (o, a, n) = (5, 3, 16);
        let batch = random_batch(o, a, n, &mut ChaCha8Rng::seed_from_u64(3));
        let bound = 0.3;
        let config = BiCqlConfig {
            hidden: vec![16],
            reward_bound: Some(bound),
            contrast: Some(contrast(0.5, 0.1)),
            ..BiCqlConfig::default()
        };
        let mut learner = BiCqlLearner::new(o, a, &config).unwrap();
        // Scale the reward net up so that f/R is well into the tanh's curve.
        for p in learner.reward.params_mut() {
            p.iter_mut().for_each(|x| *x *= 3.0);
        }
        let draws = ChaCha8Rng::seed_from_u64(17);
        let loss_at = |l: &BiCqlLearner| l.clone().reward_step(&batch, &mut draws.clone()).unwrap();
        let mut stepped = learner.clone();
        stepped.reward_step(&batch, &mut draws.clone()).unwrap();
        let last = learner.reward.layers.len() - 1;
        let analytic = [stepped.reward_grads.layers[last].bias[0], stepped.reward_grads.layers[last].weight[(0, 2)]];
        for (which, want) in analytic.into_iter().enumerate() {
            let h = 1e-3f32;
            let nudge = |l: &mut BiCqlLearner, by: f32| {
                let layer = &mut l.reward.layers[last];
                if which == 0 {
                    layer.bias[0] += by;
                } else {
                    layer.weight[(0, 2)] += by;
                }
            };
            let (mut up, mut down) = (learner.clone(), learner.clone());
            nudge(&mut up, h);
            nudge(&mut down, -h);
            let numeric = (loss_at(&up) - loss_at(&down)) / (2.0 * h as f64);
            assert!((numeric - want as f64).abs() < 2e-3 * (1.0 + numeric.abs()), "{which}: {numeric} vs {want}");
        }
        let r = learner.rewards(&batch.state_actions, &batch.next_obs);
        let f = learner.reward.forward(&batch.state_actions, &mut MlpTape::default()).clone();
        assert!(f.iter().any(|f| f.abs() > bound as f32), "the test reaches the saturation: {f}");
        for (r, f) in r.iter().zip(f.iter()) {
            assert!(r.abs() <= bound as f32 && (r - bound as f32 * (f / bound as f32).tanh()).abs() < 1e-6, "{r} {f}");
        }
        let dir = std::env::temp_dir().join(format!("bicql-bounded-{}", std::process::id()));
        let data = crate::dataset::random_transitions(o, a, 20, &mut ChaCha8Rng::seed_from_u64(4));
        let model = reward_model(&learner, &data, None, &config, None, &None, &None);
        model.save(&dir).unwrap();
        let mut loaded = RewardModel::load(&dir).unwrap();
        assert_eq!(loaded.card.kind, "bicql_reward_bounded_mlp");
        assert_eq!(loaded.evaluate(&batch.state_actions), r);
        let card = std::fs::read_to_string(dir.join("reward.json")).unwrap();
        std::fs::write(dir.join("reward.json"), card.replace("\"bound\": 0.3", "\"bound\": -0.3")).unwrap();
        let err = RewardModel::load(&dir).unwrap_err().to_string();
        assert!(err.contains("form.bound") && err.contains("reward.json"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
        let err = BiCqlConfig { reward_bound: Some(-1.0), ..BiCqlConfig::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("reward_bound"), "{err}");
    }

    /// A reward of one state reads that state alone everywhere the learner uses it (the critic's target, the
    /// reward step's regression onto the configured target, the diagnostics) and in its saved form, which pays
    /// SAC's transitions (`RewardSource::reward`) the learner's values; other actions and, for r(s), other next
    /// states change nothing, another s' changes r(s'). It is left out of config files when it is the paper's,
    /// and refused beside the options that work on [s; a].
    #[test]
    fn a_reward_of_one_state_reads_that_state_alone_and_is_saved_so() {
        let (o, a, n) = (5, 3, 16);
        let batch = random_batch(o, a, n, &mut ChaCha8Rng::seed_from_u64(3));
        let mut other_actions = batch.clone();
        other_actions.state_actions.rows_mut(o, a).fill(0.7);
        let other_next = random_batch(o, a, n, &mut ChaCha8Rng::seed_from_u64(5)).next_obs;
        for (inputs, of) in [(RewardInputs::State, StateInput::State), (RewardInputs::NextState, StateInput::NextState)]
        {
            let config = BiCqlConfig { hidden: vec![16], reward_inputs: inputs, ..BiCqlConfig::default() };
            config.validate().unwrap();
            let mut learner = BiCqlLearner::new(o, a, &config).unwrap();
            assert_eq!(learner.reward.sizes(), vec![o, 16, 1]);
            let r = learner.rewards(&batch.state_actions, &batch.next_obs);
            assert_eq!(learner.rewards(&other_actions.state_actions, &batch.next_obs), r, "{inputs:?}: the action");
            let moved = learner.rewards(&batch.state_actions, &other_next);
            match inputs {
                RewardInputs::State => assert_eq!(moved, r, "r(s) read s'"),
                _ => assert!(moved.iter().zip(r.iter()).all(|(x, y)| x != y), "r(s') did not read s'"),
            }
            let state = match inputs {
                RewardInputs::State => batch.states(o),
                _ => batch.next_obs.clone(),
            };
            assert_eq!(learner.reward.forward(&state, &mut MlpTape::default()).clone(), r);

            // The step regresses exactly these rewards onto Q(s, a) − γ (1 − d) V̂(s').
            let (m, gamma) = (config.num_samples, config.gamma as f32);
            let draws = ChaCha8Rng::seed_from_u64(17);
            let v = learner.soft_value(Critic::Online, &batch.next_obs, &batch.next_actions, m, &mut draws.clone());
            let q = learner.q.forward(&batch.state_actions, &mut learner.tapes.q_data).clone();
            let want = (0..n).map(|j| ((r[j] - (q[j] - gamma * batch.not_done[j] * v[j])) as f64).powi(2)).sum::<f64>()
                / n as f64;
            let mut stepped = learner.clone();
            let got = stepped.reward_step(&batch, &mut draws.clone()).unwrap();
            assert!((got - want).abs() <= 1e-6 * want.max(1.0), "{inputs:?}: loss {got}, want {want}");
            assert_ne!(stepped.rewards(&batch.state_actions, &batch.next_obs), r, "the step moved nothing");
            learner.q_step(&batch, &mut draws.clone()).unwrap();

            // Saved and loaded: the same values, through the transitions' API and as SAC is paid.
            let dir = std::env::temp_dir().join(format!("bicql-state-reward-{}-{of:?}", std::process::id()));
            let data = crate::dataset::random_transitions(o, a, 20, &mut ChaCha8Rng::seed_from_u64(4));
            let r = learner.rewards(&batch.state_actions, &batch.next_obs);
            let model = reward_model(&learner, &data, None, &config, None, &None, &None);
            model.save(&dir).unwrap();
            let mut loaded = RewardModel::load(&dir).unwrap();
            assert_eq!(
                (loaded.card.kind.as_str(), &loaded.card.form),
                ("bicql_reward_state_mlp", &crate::reward::RewardForm::StateMlp { of })
            );
            assert_eq!(loaded.evaluate_transitions(&batch.state_actions, &batch.next_obs), r);
            use crate::reward::RewardSource;
            let column = |m: &DMatrix<f32>, j: usize| m.column(j).iter().map(|&x| x as f64).collect::<Vec<f64>>();
            for j in [0, 7] {
                let paid = loaded.reward(
                    &column(&batch.state_actions, j)[..o],
                    &column(&batch.state_actions, j)[o..],
                    &column(&batch.next_obs, j),
                    0.0,
                );
                assert_eq!(paid, r[j] as f64, "{inputs:?}: transition {j}");
            }
            assert!(loaded.describe().contains(match of {
                StateInput::State => "reward of the state",
                StateInput::NextState => "reward of the next state",
            }));
            let json = serde_json::to_string(&config).unwrap();
            assert_eq!(serde_json::from_str::<BiCqlConfig>(&json).unwrap(), config);
            let card = std::fs::read_to_string(dir.join("reward.json")).unwrap();
            std::fs::write(dir.join("reward.json"), card.replacen("\"sizes\": [\n    5,", "\"sizes\": [\n    8,", 1))
                .unwrap();
            let err = RewardModel::load(&dir).unwrap_err().to_string();
            assert!(err.contains("sizes") && err.contains("obs_dim"), "{err}");
            std::fs::remove_dir_all(&dir).unwrap();
        }
        assert!(!serde_json::to_string(&BiCqlConfig::default()).unwrap().contains("reward_inputs"));
        let with = |config: BiCqlConfig| BiCqlConfig { reward_inputs: RewardInputs::NextState, ..config };
        for (bad, field) in [
            (with(BiCqlConfig { contrast: Some(contrast(1.0, 0.1)), ..BiCqlConfig::default() }), "contrast"),
            (with(BiCqlConfig { reward_alternatives: 2, ..BiCqlConfig::default() }), "reward_alternatives"),
            (with(BiCqlConfig { reward_bound: Some(1.0), ..BiCqlConfig::default() }), "reward_bound"),
        ] {
            let err = bad.validate().unwrap_err().to_string();
            assert!(err.contains(field) && err.contains("reward_inputs"), "{err}");
        }
    }
}
