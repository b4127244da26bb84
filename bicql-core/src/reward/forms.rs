//! The functional forms a saved reward can take, and how each is evaluated.
//!
//! * [`RewardForm::Mlp`]: r(s, a) is an MLP (BiCQL-ML's reward; every card written before the
//!   field `form` existed).
//! * [`RewardForm::BoundedMlp`]: r(s, a) = R·tanh(f(s, a)/R) of an MLP f, bounded in (−R, R)
//!   (BiCQL-ML with `reward_bound`, docs/reward-robustness.md lever 3).
//! * [`RewardForm::StateMlp`]: r(s) or r(s') — an MLP of one state alone, the one the transition
//!   starts from or the one it reaches (BiCQL-ML with `reward_inputs`).
//! * [`RewardForm::SoftQ`]: the implicit reward of an inverse soft-Q learner (IQ-Learn),
//!   ```text
//!   r(s, a, s') = Q(s, a) − γ V^π(s'),   V^π(s') = 1/M Σ_m [ Q(s', a'_m) − α log π(a'_m | s') ]
//!   a'_m = tanh(μ(s') + σ(s') ε_m),      ε_1..ε_M fixed: drawn once from the card's seed
//!   ```
//!   so the reward of a transition is one deterministic number, whatever batch it is evaluated in.
//! * [`RewardForm::PolicyRatio`]: CSIL's coherent reward of a stationary heteroscedastic policy
//!   ([`StationaryPolicy`]) against its prior,
//!   ```text
//!   r(s, a) = (1/d_a) (log π(a | s) − log p(a)),   p: the policy's own form at μ = 0, σ = σ_p
//!   ```
//!
//! The learners only produce the networks; everything a consumer needs to evaluate a reward is
//! here, so the reward format depends on no learner.

use crate::nn::gemm::{gemm, Op};
use crate::nn::{Mlp, MlpTape, NamedTensor, PolicySample, SquashedGaussian};
use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// What a saved reward computes, with the constants of its form (the `form` field of
/// `reward.json`; absent in cards written before it existed, which are [`RewardForm::Mlp`]).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum RewardForm {
    /// r(s, a): one MLP on `[s; a]`, the card's `sizes`.
    #[default]
    Mlp,
    /// r(s, a) = R·tanh(f(s, a)/R): the MLP f of the card's `sizes`, bounded by R.
    BoundedMlp {
        /// R, the bound (positive).
        bound: f64,
    },
    /// r(s) or r(s'): one MLP on a state alone, the card's `sizes` (`[obs_dim, …, 1]`).
    StateMlp {
        /// Which state of the transition the MLP reads.
        of: StateInput,
    },
    /// r(s, a, s') = Q(s, a) − γ V^π(s') (IQ-Learn's implicit reward).
    SoftQ {
        /// γ of the soft Bellman operator the critic was learnt with.
        gamma: f64,
        /// The entropy weight α of V^π.
        alpha: f64,
        /// M: actions sampled at s' for V^π(s').
        samples: usize,
        /// Seed of the fixed noise ε_1..ε_M.
        noise_seed: u64,
        /// Layer widths of the actor, `[obs_dim, ..., 2 act_dim]` (the critic's are the card's `sizes`).
        actor_sizes: Vec<usize>,
        /// The actor head's log-std range, lower end.
        log_std_min: f32,
        /// Its upper end.
        log_std_max: f32,
    },
    /// r(s, a) = (1/d_a)(log π(a|s) − log p(a)) of a [`StationaryPolicy`] (CSIL's coherent reward).
    PolicyRatio {
        /// K: the radial features (centres) of the policy.
        centres: usize,
        /// ℓ: their width, in standardised state units.
        lengthscale: f32,
        /// σ_p: the prior's std of the pre-squash action u = atanh(a).
        prior_std: f32,
        /// L: log σ(s) lies in log σ_p ± L.
        log_std_range: f32,
    },
}

impl RewardForm {
    /// The card's `kind` for this form.
    pub fn kind(&self) -> &'static str {
        match self {
            RewardForm::Mlp => "bicql_reward_mlp",
            RewardForm::BoundedMlp { .. } => "bicql_reward_bounded_mlp",
            RewardForm::StateMlp { .. } => "bicql_reward_state_mlp",
            RewardForm::SoftQ { .. } => "bicql_reward_soft_q",
            RewardForm::PolicyRatio { .. } => "bicql_reward_policy_ratio",
        }
    }
}

/// The networks of a saved reward, one variant per [`RewardForm`].
#[derive(Debug, Clone)]
pub enum RewardNets {
    /// r(s, a).
    Mlp(Mlp),
    /// R·tanh(f(s, a)/R).
    BoundedMlp(BoundedMlp),
    /// r(s) or r(s').
    StateMlp(StateMlp),
    /// Q and π of an inverse soft-Q learner.
    SoftQ(SoftQReward),
    /// A stationary policy and its prior.
    PolicyRatio(StationaryPolicy),
}

/// Which state of a transition (s, a, s') a state-only reward reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateInput {
    /// s, the state the transition starts from: r(s) pays a state whatever is done in it.
    State,
    /// s', the state it reaches: r(s') pays an action by where it leads.
    NextState,
}

/// A reward of one state alone ([`RewardForm::StateMlp`]): an MLP on s or on s'.
///
/// ```
/// use bicql_core::nn::{Activation, Init, Mlp};
/// use bicql_core::reward::{StateInput, StateMlp};
/// use nalgebra::DMatrix;
/// let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
/// let net = Mlp::new(&[2, 8, 1], Activation::Relu, Activation::Identity, Init::XavierUniform, &mut rng).unwrap();
/// let reward = StateMlp { net, of: StateInput::NextState };
/// let state_actions = DMatrix::from_column_slice(3, 2, &[0.1, 0.2, -1.0, 0.1, 0.2, 1.0]); // [s; a], two actions
/// let next_obs = DMatrix::from_column_slice(2, 2, &[0.5, 0.5, 0.5, 0.5]);
/// let r = reward.evaluate(&state_actions, &next_obs, &mut Default::default());
/// assert_eq!(r[0], r[1]); // the same s' pays the same, whatever the action
/// ```
#[derive(Debug, Clone)]
pub struct StateMlp {
    /// r: a state → 1, linear output.
    pub net: Mlp,
    /// Which state it reads.
    pub of: StateInput,
}

impl StateMlp {
    /// r for each transition: column j of `state_actions` is `[s; a]`, of `next_obs` s' (which may
    /// have 0 rows for a reward of s).
    ///
    /// # Panics
    /// For a reward of s' given no s' (a programmer error: [`crate::reward::RewardModel`] always
    /// passes it).
    pub fn evaluate(&self, state_actions: &DMatrix<f32>, next_obs: &DMatrix<f32>, tape: &mut MlpTape) -> DMatrix<f32> {
        let o = self.net.input_dim();
        match self.of {
            StateInput::State => self.net.forward(&state_actions.rows(0, o).into_owned(), tape).clone(),
            StateInput::NextState => {
                assert_eq!(next_obs.nrows(), o, "a reward of s' needs the transitions' next states");
                self.net.forward(next_obs, tape).clone()
            }
        }
    }
}

/// A reward bounded in (−R, R): r = R·tanh(f/R) of an MLP f ([`RewardForm::BoundedMlp`]). Near
/// 0 it is f itself; it saturates smoothly toward ±R.
///
/// ```
/// use bicql_core::reward::BoundedMlp;
/// let f = nalgebra::DMatrix::from_row_slice(1, 3, &[0.01f32, 3.0, -1e6]);
/// let r = BoundedMlp::bound_values(f, 2.0);
/// assert!((r[0] - 0.01).abs() < 1e-6 && r[1] < 2.0 && r[1] > 1.8 && r[2] == -2.0);
/// ```
#[derive(Debug, Clone)]
pub struct BoundedMlp {
    /// f: `[s; a]` → 1, linear output.
    pub net: Mlp,
    /// R.
    pub bound: f32,
}

impl BoundedMlp {
    /// R·tanh(f/R) of each value of `f`.
    pub fn bound_values(mut f: DMatrix<f32>, bound: f32) -> DMatrix<f32> {
        f.apply(|x| *x = bound * (*x / bound).tanh());
        f
    }

    /// r for each column of `state_actions`.
    pub fn evaluate(&self, state_actions: &DMatrix<f32>, tape: &mut MlpTape) -> DMatrix<f32> {
        BoundedMlp::bound_values(self.net.forward(state_actions, tape).clone(), self.bound)
    }
}

/// The implicit reward Q(s, a) − γ V^π(s') ([`RewardForm::SoftQ`]).
#[derive(Debug, Clone)]
pub struct SoftQReward {
    /// Q(s, a): `[s; a]` → 1.
    pub critic: Mlp,
    /// π's network: s → `[μ; raw log-std]`.
    pub actor: Mlp,
    /// π's tanh-squashed Gaussian head.
    pub head: SquashedGaussian,
    /// γ.
    pub gamma: f64,
    /// α.
    pub alpha: f64,
    /// The fixed noise, `act_dim × M`.
    pub noise: DMatrix<f32>,
    /// The noise's seed (kept for the card).
    pub noise_seed: u64,
}

/// Transitions are evaluated this many at a time (bounds the memory of V^π's M samples each).
const CHUNK: usize = 1024;

impl SoftQReward {
    /// A reward from a learnt critic and actor, with M = `samples` noise vectors from `noise_seed`.
    pub fn new(
        critic: Mlp,
        actor: Mlp,
        head: SquashedGaussian,
        gamma: f64,
        alpha: f64,
        samples: usize,
        noise_seed: u64,
    ) -> Self {
        let d = head.action_dim;
        let mut rng = ChaCha8Rng::seed_from_u64(noise_seed);
        let noise = DMatrix::from_fn(d, samples.max(1), |_, _| StandardNormal.sample(&mut rng));
        SoftQReward { critic, actor, head, gamma, alpha, noise, noise_seed }
    }

    /// V^π(s) for each column of `obs`, with the fixed noise.
    pub fn soft_value(&self, obs: &DMatrix<f32>) -> Vec<f32> {
        let (o, n, m, d) = (obs.nrows(), obs.ncols(), self.noise.ncols(), self.head.action_dim);
        let mut tape = MlpTape::default();
        let head = self.actor.forward(obs, &mut tape).clone();
        // Column m·n + j: state j with noise m.
        let repeated = DMatrix::from_fn(head.nrows(), n * m, |r, c| head[(r, c % n)]);
        let noise = DMatrix::from_fn(d, n * m, |r, c| self.noise[(r, c / n)]);
        let mut sample = PolicySample::default();
        self.head.sample_with_noise(&repeated, &noise, &mut sample);
        let mut x = DMatrix::zeros(o + d, n * m);
        for c in 0..n * m {
            x.view_mut((0, c), (o, 1)).copy_from(&obs.column(c % n));
            x.view_mut((o, c), (d, 1)).copy_from(&sample.action.column(c));
        }
        let mut critic_tape = MlpTape::default();
        let q = self.critic.forward(&x, &mut critic_tape);
        (0..n)
            .map(|j| {
                (0..m).map(|k| q[k * n + j] - self.alpha as f32 * sample.log_prob[k * n + j]).sum::<f32>() / m as f32
            })
            .collect()
    }

    /// r for each column: `state_actions` `[s; a]`, `next_obs` s'.
    pub fn evaluate(&self, state_actions: &DMatrix<f32>, next_obs: &DMatrix<f32>) -> Vec<f32> {
        let mut out = Vec::with_capacity(state_actions.ncols());
        for start in (0..state_actions.ncols()).step_by(CHUNK) {
            let k = CHUNK.min(state_actions.ncols() - start);
            let x = state_actions.columns(start, k).clone_owned();
            let q = self.critic.forward(&x, &mut MlpTape::default()).clone();
            let v = self.soft_value(&next_obs.columns(start, k).clone_owned());
            out.extend((0..k).map(|j| q[j] - self.gamma as f32 * v[j]));
        }
        out
    }
}

/// The largest |a| whose atanh is taken (actions on the box's edge would have u = ±∞).
const ACTION_EDGE: f64 = 1.0 - 1e-6;

/// A heteroscedastic tanh-Gaussian policy on stationary features, as CSIL asks for: far from the
/// data it returns to its prior.
///
/// ```text
/// s̃ = (s − mean) / std                                  (the demonstrations' statistics)
/// φ_k(s) = exp(−‖s̃ − c_k‖² / (2ℓ²)),  k = 1..K          (radial features: a stationary kernel's)
/// [μ; ρ] = W φ(s)                                        (no bias: φ → 0 gives μ = 0, ρ = 0)
/// log σ = log σ_p + L tanh(ρ / L)
/// u ~ N(μ, σ²), a = tanh(u);   prior p: u ~ N(0, σ_p²), a = tanh(u)
/// ```
/// The squash's Jacobian is common to π and p, so it cancels in log π − log p. Far from every
/// centre φ underflows to 0: π is the prior there and the reward is exactly 0.
#[derive(Debug, Clone, PartialEq)]
pub struct StationaryPolicy {
    /// Per-entry mean of the states the policy was fitted on.
    pub obs_mean: Vec<f32>,
    /// Per-entry std (floored) of those states.
    pub obs_std: Vec<f32>,
    /// The centres c_k in standardised units, `obs_dim × K`.
    pub centres: DMatrix<f32>,
    /// ℓ.
    pub lengthscale: f32,
    /// W, `2 act_dim × K`: mean rows, then raw log-std rows.
    pub weights: DMatrix<f32>,
    /// σ_p.
    pub prior_std: f32,
    /// L.
    pub log_std_range: f32,
}

/// The policy's outputs for a batch, with what its gradient needs.
#[derive(Debug, Clone, Default)]
pub struct StationaryOutput {
    /// φ(s), `K × n`.
    pub features: DMatrix<f32>,
    /// μ, `d × n`.
    pub mean: DMatrix<f32>,
    /// log σ, `d × n`.
    pub log_std: DMatrix<f32>,
    /// tanh(ρ / L), `d × n` (for dlog σ/dρ = 1 − tanh²).
    pub tanh_raw: DMatrix<f32>,
}

impl StationaryPolicy {
    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.centres.nrows()
    }

    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.weights.nrows() / 2
    }

    /// φ, μ and log σ for each column of `obs` (raw states).
    pub fn forward(&self, obs: &DMatrix<f32>) -> StationaryOutput {
        let (o, n, k, d) = (self.obs_dim(), obs.ncols(), self.centres.ncols(), self.act_dim());
        let z = DMatrix::from_fn(o, n, |r, c| (obs[(r, c)] - self.obs_mean[r]) / self.obs_std[r]);
        // ‖z − c‖² = ‖z‖² + ‖c‖² − 2 cᵀz, the cross term as one product.
        let mut cross = DMatrix::zeros(k, n);
        gemm(1.0, &self.centres, Op::Tr, &z, Op::Id, 0.0, &mut cross);
        let z_sq: Vec<f32> = z.column_iter().map(|c| c.norm_squared()).collect();
        let c_sq: Vec<f32> = self.centres.column_iter().map(|c| c.norm_squared()).collect();
        let scale = 1.0 / (2.0 * self.lengthscale * self.lengthscale);
        let features =
            DMatrix::from_fn(k, n, |r, c| (-(z_sq[c] + c_sq[r] - 2.0 * cross[(r, c)]).max(0.0) * scale).exp());
        let mut head = DMatrix::zeros(2 * d, n);
        gemm(1.0, &self.weights, Op::Id, &features, Op::Id, 0.0, &mut head);
        let tanh_raw = DMatrix::from_fn(d, n, |r, c| (head[(d + r, c)] / self.log_std_range).tanh());
        let log_prior = self.prior_std.ln();
        let log_std = tanh_raw.map(|t| log_prior + self.log_std_range * t);
        StationaryOutput { features, mean: head.rows(0, d).clone_owned(), log_std, tanh_raw }
    }

    /// u = atanh(a), with a clamped inside the box's edge.
    pub fn pre_squash(a: f32) -> f64 {
        (a as f64).clamp(-ACTION_EDGE, ACTION_EDGE).atanh()
    }

    /// (1/d)(log π(a|s) − log p(a)) for each column, from the policy's outputs `out` and the actions.
    pub fn log_ratio(&self, out: &StationaryOutput, actions: &DMatrix<f32>) -> Vec<f32> {
        let d = self.act_dim();
        let (log_prior, prior_var) = (self.prior_std.ln() as f64, (self.prior_std as f64).powi(2));
        (0..actions.ncols())
            .map(|j| {
                let mut total = 0.0f64;
                for i in 0..d {
                    let u = Self::pre_squash(actions[(i, j)]);
                    let (mu, log_std) = (out.mean[(i, j)] as f64, out.log_std[(i, j)] as f64);
                    let z = (u - mu) / log_std.exp();
                    total += -0.5 * z * z - log_std + 0.5 * u * u / prior_var + log_prior;
                }
                (total / d as f64) as f32
            })
            .collect()
    }

    /// The reward of each column of `state_actions` (`[s; a]`).
    pub fn evaluate(&self, state_actions: &DMatrix<f32>) -> Vec<f32> {
        let (o, d) = (self.obs_dim(), self.act_dim());
        let mut out = Vec::with_capacity(state_actions.ncols());
        for start in (0..state_actions.ncols()).step_by(CHUNK) {
            let k = CHUNK.min(state_actions.ncols() - start);
            let x = state_actions.columns(start, k);
            let outputs = self.forward(&x.rows(0, o).clone_owned());
            out.extend(self.log_ratio(&outputs, &x.rows(o, d).clone_owned()));
        }
        out
    }

    /// The tensors of the policy (`obs_mean`, `obs_std`, `centres` `[K, obs_dim]`, `weights` `[2 d, K]`, row-major).
    pub fn named_tensors(&self) -> Vec<NamedTensor> {
        let row_major = |m: &DMatrix<f32>| m.transpose().as_slice().to_vec();
        vec![
            NamedTensor { name: "obs_mean".into(), shape: vec![self.obs_mean.len()], data: self.obs_mean.clone() },
            NamedTensor { name: "obs_std".into(), shape: vec![self.obs_std.len()], data: self.obs_std.clone() },
            NamedTensor {
                name: "centres".into(),
                shape: vec![self.centres.ncols(), self.centres.nrows()],
                data: self.centres.as_slice().to_vec(), // column-major o × K = row-major K × o
            },
            NamedTensor {
                name: "weights".into(),
                shape: vec![self.weights.nrows(), self.weights.ncols()],
                data: row_major(&self.weights),
            },
        ]
    }

    /// The policy from [`StationaryPolicy::named_tensors`] and the form's constants; the error
    /// names the tensor that is missing or of the wrong shape.
    pub fn from_tensors(
        tensors: &[NamedTensor],
        obs_dim: usize,
        act_dim: usize,
        centres: usize,
        lengthscale: f32,
        prior_std: f32,
        log_std_range: f32,
    ) -> Result<StationaryPolicy, String> {
        let find = |name: &str, shape: Vec<usize>| -> Result<Vec<f32>, String> {
            let t = tensors.iter().find(|t| t.name == name).ok_or(format!("no tensor `{name}`"))?;
            if t.shape != shape || t.data.len() != shape.iter().product::<usize>() {
                return Err(format!("tensor `{name}` has shape {:?}, the card says {shape:?}", t.shape));
            }
            Ok(t.data.clone())
        };
        let obs_mean = find("obs_mean", vec![obs_dim])?;
        let obs_std = find("obs_std", vec![obs_dim])?;
        let c = find("centres", vec![centres, obs_dim])?;
        let w = find("weights", vec![2 * act_dim, centres])?;
        if obs_std.iter().any(|&s| !(s > 0.0 && s.is_finite())) {
            return Err("tensor `obs_std` must be positive and finite".into());
        }
        Ok(StationaryPolicy {
            obs_mean,
            obs_std,
            centres: DMatrix::from_column_slice(obs_dim, centres, &c),
            lengthscale,
            weights: DMatrix::from_row_slice(2 * act_dim, centres, &w),
            prior_std,
            log_std_range,
        })
    }
}
