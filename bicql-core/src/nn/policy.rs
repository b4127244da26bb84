//! The tanh-squashed diagonal Gaussian policy head of SAC (CleanRL's `Actor.get_action`), with its backward pass.
//!
//! A network outputs, per sample (column), `2 d` numbers: the mean `mu` (rows `0..d`) and a raw log-std `r`
//! (rows `d..2d`). The head then computes, with noise `eps ~ N(0, I)` drawn from the caller's RNG:
//! ```text
//! log_std = min + (max - min) * (tanh(r) + 1) / 2        # CleanRL's smooth squash into [min, max] = [-5, 2]
//! u       = mu + exp(log_std) * eps                      # reparameterised Gaussian sample
//! a       = tanh(u)                                      # action in (-1, 1)^d
//! log_pi  = sum_i [ -eps_i²/2 - log_std_i - log(2π)/2 - log(1 - tanh(u_i)²) ]
//! log(1 - tanh(u)²) = 2 (log 2 - u - softplus(-2u))      # exact and stable, unlike CleanRL's `+ 1e-6`
//! ```
//! and the deterministic (evaluation) action is `tanh(mu)`.
//!
//! Backward: given `dL/da` (`d x batch`) and `dL/dlog_pi` (`1 x batch`), [`SquashedGaussian::backward`] writes
//! `dL/d(head output)` (`2d x batch`), which the caller passes to [`crate::nn::Mlp::backward`]. With `eps` fixed
//! (the reparameterisation trick): `dlog_pi/du = 2 tanh(u) = 2a`, `dlog_pi/dlog_std = -1` (direct) and
//! `du/dlog_std = std * eps`, so with `g_u = dL/da (1 - a²) + dL/dlog_pi 2a`:
//! `dL/dmu = g_u`, `dL/dlog_std = g_u std eps - dL/dlog_pi`, and `dL/dr = dL/dlog_std (max - min)(1 - tanh(r)²)/2`.

use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// `log(2π)/2`.
const HALF_LOG_2PI: f32 = 0.918_938_5;

/// The squashed Gaussian head for `action_dim`-dimensional actions in `(-1, 1)`.
///
/// ```
/// use bicql_core::nn::{PolicySample, SquashedGaussian};
/// use nalgebra::DMatrix;
/// use rand::SeedableRng;
/// let head = SquashedGaussian::new(6);
/// let net_output = DMatrix::<f32>::zeros(head.head_dim(), 256); // from the actor MLP
/// let mut sample = PolicySample::default();
/// head.sample(&net_output, &mut rand_chacha::ChaCha8Rng::seed_from_u64(0), &mut sample);
/// assert_eq!(sample.action.shape(), (6, 256));
/// assert_eq!(sample.log_prob.shape(), (1, 256));
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SquashedGaussian {
    /// `d`, the action dimension.
    pub action_dim: usize,
    /// Lower end of the log-std range (CleanRL: -5).
    pub log_std_min: f32,
    /// Upper end of the log-std range (CleanRL: 2).
    pub log_std_max: f32,
}

/// One batch of sampled actions with what their backward pass needs; reuse it across steps (no allocation once
/// sized).
#[derive(Clone, Debug, Default)]
pub struct PolicySample {
    /// `a = tanh(u)`, `d x batch`.
    pub action: DMatrix<f32>,
    /// `log pi(a | s)`, `1 x batch`.
    pub log_prob: DMatrix<f32>,
    /// The standard-normal noise `eps`, `d x batch`, column by column as drawn.
    pub noise: DMatrix<f32>,
    /// `exp(log_std)`, `d x batch`.
    std: DMatrix<f32>,
    /// `tanh(r)` of the raw log-std, `d x batch`.
    tanh_raw_log_std: DMatrix<f32>,
}

impl SquashedGaussian {
    /// A head with CleanRL's log-std range `[-5, 2]`.
    pub fn new(action_dim: usize) -> Self {
        SquashedGaussian { action_dim, log_std_min: -5.0, log_std_max: 2.0 }
    }

    /// Rows the network must output: `2 * action_dim` (means, then raw log-stds).
    pub fn head_dim(&self) -> usize {
        2 * self.action_dim
    }

    /// Draws `eps` from `rng` (per column, dimension by dimension) and runs [`SquashedGaussian::sample_with_noise`].
    pub fn sample(&self, head: &DMatrix<f32>, rng: &mut impl Rng, out: &mut PolicySample) {
        self.draw_noise(head.ncols(), rng, out);
        self.forward_from_noise(head, out);
    }

    /// The first half of [`SquashedGaussian::sample`]: draws `eps` for `batch` columns into `out.noise`, exactly
    /// as `sample` draws it. With [`SquashedGaussian::sample_drawn`] it lets a caller draw several batches' noise
    /// from one RNG in order and then transform them on different threads, with the same bits as sampling them one
    /// after the other.
    ///
    /// ```
    /// use bicql_core::nn::policy::{PolicySample, SquashedGaussian};
    /// use nalgebra::DMatrix;
    /// use rand::SeedableRng;
    /// let head = SquashedGaussian::new(2);
    /// let out = DMatrix::from_fn(4, 3, |i, j| (i as f32 - j as f32) * 0.3);
    /// let (mut at_once, mut in_halves) = (PolicySample::default(), PolicySample::default());
    /// head.sample(&out, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7), &mut at_once);
    /// head.draw_noise(3, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7), &mut in_halves);
    /// head.sample_drawn(&out, &mut in_halves);
    /// assert_eq!(at_once.action, in_halves.action);
    /// assert_eq!(at_once.log_prob, in_halves.log_prob);
    /// ```
    pub fn draw_noise(&self, batch: usize, rng: &mut impl Rng, out: &mut PolicySample) {
        resize(&mut out.noise, self.action_dim, batch);
        out.noise.iter_mut().for_each(|e| *e = rng.sample(StandardNormal));
    }

    /// The second half of [`SquashedGaussian::sample`]: the sample for the noise already in `out.noise` (drawn by
    /// [`SquashedGaussian::draw_noise`] for `head.ncols()` columns).
    ///
    /// # Panics
    /// When `out.noise` is not `action_dim × head.ncols()`.
    pub fn sample_drawn(&self, head: &DMatrix<f32>, out: &mut PolicySample) {
        assert_eq!(
            out.noise.shape(),
            (self.action_dim, head.ncols()),
            "SquashedGaussian: noise drawn for another batch"
        );
        self.forward_from_noise(head, out);
    }

    /// The sample for given noise `noise` (`d x batch`), e.g. for tests or to replay a draw.
    pub fn sample_with_noise(&self, head: &DMatrix<f32>, noise: &DMatrix<f32>, out: &mut PolicySample) {
        assert_eq!(noise.shape(), (self.action_dim, head.ncols()), "SquashedGaussian: noise shape");
        resize(&mut out.noise, self.action_dim, head.ncols());
        out.noise.copy_from(noise);
        self.forward_from_noise(head, out);
    }

    fn forward_from_noise(&self, head: &DMatrix<f32>, out: &mut PolicySample) {
        let (d, batch) = (self.action_dim, head.ncols());
        assert_eq!(head.nrows(), self.head_dim(), "SquashedGaussian: head rows");
        resize(&mut out.action, d, batch);
        resize(&mut out.log_prob, 1, batch);
        resize(&mut out.std, d, batch);
        resize(&mut out.tanh_raw_log_std, d, batch);
        let half_range = 0.5 * (self.log_std_max - self.log_std_min);
        for j in 0..batch {
            let column = head.column(j);
            let mut log_prob = 0.0f32;
            for i in 0..d {
                let (mu, raw) = (column[i], column[d + i]);
                let t = raw.tanh();
                let log_std = self.log_std_min + half_range * (t + 1.0);
                let std = log_std.exp();
                let eps = out.noise[(i, j)];
                let u = mu + std * eps;
                out.action[(i, j)] = u.tanh();
                out.std[(i, j)] = std;
                out.tanh_raw_log_std[(i, j)] = t;
                log_prob += -0.5 * eps * eps - log_std - HALF_LOG_2PI - log_one_minus_tanh_sq(u);
            }
            out.log_prob[(0, j)] = log_prob;
        }
    }

    /// The deterministic action `tanh(mu)` into `action` (`d x batch`, resized if needed).
    pub fn deterministic(&self, head: &DMatrix<f32>, action: &mut DMatrix<f32>) {
        assert_eq!(head.nrows(), self.head_dim(), "SquashedGaussian: head rows");
        resize(action, self.action_dim, head.ncols());
        for j in 0..head.ncols() {
            for i in 0..self.action_dim {
                action[(i, j)] = head[(i, j)].tanh();
            }
        }
    }

    /// `dL/d(head output)` (`2d x batch`, resized if needed) from `d_action = dL/da` (`d x batch`) and
    /// `d_log_prob = dL/dlog_pi` (`1 x batch`) for the sample `sample` (see the module doc for the formulas).
    ///
    /// # Panics
    /// If the shapes do not match the sample (a programmer error).
    ///
    /// # Example: the SAC actor loss `mean(alpha * log_pi - Q(s, a))`
    /// ```
    /// use bicql_core::nn::{Activation, GradMode, Init, InputGrad, Mlp, MlpTape, PolicySample, SquashedGaussian};
    /// use nalgebra::DMatrix;
    /// use rand::SeedableRng;
    /// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    /// let (obs_dim, act_dim, batch, alpha) = (17, 6, 256, 0.2f32);
    /// let head = SquashedGaussian::new(act_dim);
    /// let actor = Mlp::new(&[obs_dim, 256, 256, head.head_dim()], Activation::Relu, Activation::Identity,
    ///     Init::TorchDefault, &mut rng)?;
    /// let critic = Mlp::new(&[obs_dim + act_dim, 256, 256, 1], Activation::Relu, Activation::Identity,
    ///     Init::TorchDefault, &mut rng)?;
    /// let obs = DMatrix::<f32>::zeros(obs_dim, batch);
    /// let (mut actor_tape, mut critic_tape, mut sample) = (MlpTape::default(), MlpTape::default(), PolicySample::default());
    /// head.sample(actor.forward(&obs, &mut actor_tape), &mut rng, &mut sample);
    /// // Q(s, a(s)) with the critic's input gradient, to get dL/da.
    /// let input = critic.input_mut(&mut critic_tape, batch);
    /// input.rows_mut(0, obs_dim).copy_from(&obs);
    /// input.rows_mut(obs_dim, act_dim).copy_from(&sample.action);
    /// critic.forward_tape(&mut critic_tape);
    /// let d_q = DMatrix::from_element(1, batch, -1.0 / batch as f32);
    /// let mut critic_grads = critic.zero_grads(); // not applied: only the actor is updated by this loss
    /// critic.backward(&mut critic_tape, &d_q, &mut critic_grads, GradMode::Overwrite, InputGrad::Compute);
    /// let d_action = critic_tape.input_grad().unwrap().rows(obs_dim, act_dim).clone_owned();
    /// let d_log_prob = DMatrix::from_element(1, batch, alpha / batch as f32);
    /// let mut d_head = DMatrix::zeros(0, 0);
    /// head.backward(&sample, &d_action, &d_log_prob, &mut d_head);
    /// let mut actor_grads = actor.zero_grads();
    /// actor.backward(&mut actor_tape, &d_head, &mut actor_grads, GradMode::Overwrite, InputGrad::Skip);
    /// # Ok::<(), bicql_core::nn::NnError>(())
    /// ```
    pub fn backward(
        &self,
        sample: &PolicySample,
        d_action: &DMatrix<f32>,
        d_log_prob: &DMatrix<f32>,
        d_head: &mut DMatrix<f32>,
    ) {
        let (d, batch) = sample.action.shape();
        assert_eq!(d_action.shape(), (d, batch), "SquashedGaussian::backward: d_action shape");
        assert_eq!(d_log_prob.shape(), (1, batch), "SquashedGaussian::backward: d_log_prob shape");
        resize(d_head, 2 * d, batch);
        let half_range = 0.5 * (self.log_std_max - self.log_std_min);
        for j in 0..batch {
            let g_logp = d_log_prob[(0, j)];
            for i in 0..d {
                let a = sample.action[(i, j)];
                let g_u = d_action[(i, j)] * (1.0 - a * a) + g_logp * 2.0 * a;
                let g_log_std = g_u * sample.std[(i, j)] * sample.noise[(i, j)] - g_logp;
                let t = sample.tanh_raw_log_std[(i, j)];
                d_head[(i, j)] = g_u;
                d_head[(d + i, j)] = g_log_std * half_range * (1.0 - t * t);
            }
        }
    }
}

/// `log(1 - tanh(u)²) = 2 (log 2 - u - softplus(-2u))`, finite for every finite `u`.
pub fn log_one_minus_tanh_sq(u: f32) -> f32 {
    2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u))
}

/// `log(1 + exp(x))` without overflow.
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

fn resize(m: &mut DMatrix<f32>, rows: usize, cols: usize) {
    if m.shape() != (rows, cols) {
        *m = DMatrix::zeros(rows, cols);
    }
}
