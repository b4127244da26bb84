//! The soft value of a state over a box of actions, estimated by importance sampling.
//!
//! `V(s) = τ log Z(s)`, `Z(s) = ∫_A exp(Q(s, a)/τ) da` over `A = [-1, 1]^d`. With `M` actions
//! `a_i ~ q(·|s)`:
//! ```text
//! V̂(s) = τ [ logsumexp_i ( Q(s, a_i)/τ − log q(a_i|s) ) − log M ]
//! ```
//! `exp(V̂/τ)` is an unbiased estimate of `Z`; `V̂` itself is biased low (Jensen). For the
//! uniform proposal `log q = −d log 2` (minus the log-volume of the box), the constant CQL(H)
//! adds. The gradient of `V̂` with respect to each `Q(s, a_i)` is the importance weight
//! `w_i = softmax_i(Q(s, a_i)/τ − log q(a_i|s))`, which is how the conservative penalty
//! pushes sampled actions down.
//!
//! Two proposals. The uniform one is CQL(H)'s. With it, once Q peaks sharply at the expert's
//! action, few of the M samples land near the peak and V̂ falls far below V (the failure mode
//! the design note describes: the reward target `Q − γV̂(s')` then over-credits expert actions
//! and the error feeds back every outer iteration). The mixture proposal draws a fixed share of
//! the M actions from a Gaussian around a centre action (the data's own action at `s`, the next
//! data action at `s'`), truncated to the box, and the rest uniformly; every sample is weighted
//! by the exact mixture density `q = (1 − w) 2^{−d} + w Π_k N_[−1,1](a_k; μ_k, σ)`. Drawing exact
//! shares (rather than a component per draw) with the mixture density in the weight is the
//! balance-heuristic multiple-importance estimator, still unbiased for Z. The centre comes from
//! the data, never from a policy, so the learner stays policy-free.

use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The widest Gaussian part a [`Proposal::Mixture`] may have, in action units: truncated to the box
/// `[-1, 1]` it is nearly uniform there already, and its draws are made by rejection.
pub const MAX_PROPOSAL_STD: f64 = 10.0;

/// Where the `M` actions per state come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Proposal {
    /// Uniform over `[-1, 1]^d`: `log q = −d log 2`.
    Uniform,
    /// A share `gaussian_share` of the M actions from a Gaussian of standard deviation `std`
    /// per dimension around the centre action, truncated to the box; the rest uniform.
    Mixture {
        /// Fraction of the M actions drawn from the Gaussian, strictly between 0 and 1
        /// ([`Proposal::gaussian_count`] rounds it); the share actually drawn is the mixture
        /// density's w.
        gaussian_share: f64,
        /// Standard deviation σ of the Gaussian per dimension, in action units (the box is [-1,
        /// 1]), before truncation.
        std: f64,
    },
}

impl Proposal {
    /// Checks the parameters, naming the field that is off.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            Proposal::Uniform => Ok(()),
            Proposal::Mixture { gaussian_share, std } => {
                if !(gaussian_share > 0.0 && gaussian_share < 1.0) {
                    return Err(format!(
                        "proposal.gaussian_share is {gaussian_share}; it must lie strictly between 0 and 1 (the uniform part keeps every action possible)"
                    ));
                }
                if !(std.is_finite() && std > 0.0 && std <= MAX_PROPOSAL_STD) {
                    return Err(format!(
                        "proposal.std is {std}; it must be a positive number at most {MAX_PROPOSAL_STD} (the box is \
                         [-1, 1]: a wider Gaussian is the uniform part again, and is drawn by rejection)"
                    ));
                }
                Ok(())
            }
        }
    }

    /// How many of `m` actions come from the Gaussian part (at least one and at most m − 1
    /// when m ≥ 2, so both parts are always drawn).
    pub fn gaussian_count(&self, m: usize) -> usize {
        match *self {
            Proposal::Uniform => 0,
            Proposal::Mixture { gaussian_share, .. } => {
                if m < 2 {
                    0
                } else {
                    ((gaussian_share * m as f64).round() as usize).clamp(1, m - 1)
                }
            }
        }
    }

    /// Writes the critic inputs for `M` proposal actions per state and their `log q`: column
    /// `j·M + i` of `input` is `[s_j; a_ji]`, with `states` `obs_dim × B`, `input`
    /// `(obs_dim + d) × (B·M)` and `log_q` `B·M` long. `centres` (`d × B`) are the Gaussian
    /// part's centre actions; the uniform proposal ignores them.
    pub fn fill_inputs(
        &self,
        states: &DMatrix<f32>,
        centres: &DMatrix<f32>,
        m: usize,
        rng: &mut impl Rng,
        input: &mut DMatrix<f32>,
        log_q: &mut Vec<f32>,
    ) {
        let (o, b) = states.shape();
        let d = input.nrows() - o;
        assert_eq!(input.ncols(), b * m, "proposal inputs: columns");
        log_q.clear();
        log_q.resize(b * m, 0.0);
        let log_uniform = -(d as f64) * std::f64::consts::LN_2;
        let gaussian = self.gaussian_count(m);
        // The draws, in one fixed order from `rng` (so results never depend on the thread count).
        for j in 0..b {
            let centre = centres.column(j);
            for i in 0..m {
                let mut column = input.column_mut(j * m + i);
                column.rows_mut(0, o).copy_from(&states.column(j));
                for k in 0..d {
                    column[o + k] = match *self {
                        Proposal::Mixture { std, .. } if i < gaussian => {
                            truncated_normal((centre[k] as f64).clamp(-1.0, 1.0), std, rng) as f32
                        }
                        _ => rng.gen::<f32>() * 2.0 - 1.0,
                    };
                }
            }
        }
        let Proposal::Mixture { std, .. } = *self else {
            log_q.iter_mut().for_each(|l| *l = log_uniform as f32);
            return;
        };
        if gaussian == 0 {
            // M = 1: the one action was drawn uniformly, so its density is the uniform one.
            log_q.iter_mut().for_each(|l| *l = log_uniform as f32);
            return;
        }
        // The density of the mixture with the share actually drawn (gaussian / M), not the
        // configured one: a fixed count per part makes this the deterministic-mixture estimator,
        // unbiased only with the realised share (they agree when share × M is an integer, as at
        // the defaults: 5 of 10, 25 of 50, 250 of 500).
        let gaussian_share = gaussian as f64 / m as f64;
        // The densities, state by state on the pool (no randomness left, so the split cannot
        // change a bit): log q = logaddexp(log(1 − w) + log 2^{−d}, log w + Σ_k log N_[−1,1]).
        let (ln_std, half_ln_2pi) = (std.ln(), 0.5 * (2.0 * std::f64::consts::PI).ln());
        let (ln_share, ln_rest) = (gaussian_share.ln(), (1.0 - gaussian_share).ln());
        let input = &*input;
        log_q.par_chunks_mut(m).enumerate().for_each(|(j, log_q)| {
            let centre = centres.column(j);
            // log of the probability a N(μ_k, σ) draw lands in [−1, 1]: the truncation.
            let mut mass = vec![0.0f64; d];
            for (k, mass) in mass.iter_mut().enumerate() {
                let mu = (centre[k] as f64).clamp(-1.0, 1.0);
                *mass = (normal_cdf((1.0 - mu) / std) - normal_cdf((-1.0 - mu) / std)).max(1e-300).ln();
            }
            for (i, log_q) in log_q.iter_mut().enumerate() {
                let column = input.column(j * m + i);
                let mut log_gauss = 0.0;
                for k in 0..d {
                    let mu = (centre[k] as f64).clamp(-1.0, 1.0);
                    let z = (column[o + k] as f64 - mu) / std;
                    log_gauss += -0.5 * z * z - ln_std - half_ln_2pi - mass[k];
                }
                let a = ln_rest + log_uniform;
                let c = ln_share + log_gauss;
                let hi = a.max(c);
                *log_q = (hi + ((a - hi).exp() + (c - hi).exp()).ln()) as f32;
            }
        });
    }
}

/// Φ(x), the standard normal CDF.
fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

/// One draw of N(μ, σ) conditioned on [−1, 1], by rejection. μ lies in the box, so for σ ≤ 1 at
/// least a third of the draws are kept, and for σ up to [`MAX_PROPOSAL_STD`] about 8 % or more.
fn truncated_normal(mu: f64, std: f64, rng: &mut impl Rng) -> f64 {
    loop {
        let z: f64 = rng.sample(StandardNormal);
        let x = mu + std * z;
        if (-1.0..=1.0).contains(&x) {
            return x;
        }
    }
}

/// `V̂` for each state from the critic values of its `M` sampled actions (`q_values` is
/// `1 × (B·M)`, state-major) and their proposal log-densities `log_q`, and optionally the
/// importance weights `w` (same shape).
pub fn estimate(
    q_values: &DMatrix<f32>,
    m: usize,
    log_q: &[f32],
    temperature: f32,
    mut weights: Option<&mut DMatrix<f32>>,
) -> DMatrix<f32> {
    let b = q_values.len() / m;
    let log_m = (m as f32).ln();
    DMatrix::from_fn(1, b, |_, j| {
        let logits = (0..m).map(|i| q_values[j * m + i] / temperature - log_q[j * m + i]);
        let max = logits.clone().fold(f32::NEG_INFINITY, f32::max);
        let sum: f32 = logits.clone().map(|l| (l - max).exp()).sum();
        if let Some(w) = weights.as_deref_mut() {
            for (i, l) in logits.enumerate() {
                w[j * m + i] = (l - max).exp() / sum;
            }
        }
        temperature * (max + sum.ln() - log_m)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const MIXTURE: Proposal = Proposal::Mixture { gaussian_share: 0.5, std: 0.3 };

    /// `n` states (all zero, 2 wide) with `m` proposal actions each, all centred on `centre`.
    fn draw(proposal: Proposal, centre: &[f32], n: usize, m: usize, seed: u64) -> (DMatrix<f32>, Vec<f32>) {
        let d = centre.len();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let states = DMatrix::<f32>::zeros(2, n);
        let centres = DMatrix::from_fn(d, n, |k, _| centre[k]);
        let mut input = DMatrix::<f32>::zeros(2 + d, n * m);
        let mut log_q = Vec::new();
        proposal.fill_inputs(&states, &centres, m, &mut rng, &mut input, &mut log_q);
        assert!(input.rows(0, 2).iter().all(|&x| x == 0.0), "the states go into every column");
        assert!(input.rows(2, d).iter().all(|&x| (-1.0..=1.0).contains(&x)), "actions stay in the box");
        (input, log_q)
    }

    #[test]
    fn a_gaussian_part_too_wide_to_draw_by_rejection_is_refused() {
        let wide = Proposal::Mixture { gaussian_share: 0.5, std: 1e300 };
        let err = wide.validate().unwrap_err();
        assert!(err.contains("proposal.std") && err.contains("at most"), "{err}");
        // The widest allowed one still draws (about one draw in twelve is kept).
        let widest = Proposal::Mixture { gaussian_share: 0.5, std: MAX_PROPOSAL_STD };
        assert!(widest.validate().is_ok());
        let (x, _) = draw(widest, &[1.0, -1.0, 0.0], 3, 8, 2);
        assert!(x.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn the_density_uses_the_share_actually_drawn() {
        // share 0.3 of M = 4 draws round(1.2) = 1 Gaussian action: the density's weight must be
        // 1/4, so a configuration with share 0.25 gives the same log q bit for bit.
        let (_, a) = draw(Proposal::Mixture { gaussian_share: 0.3, std: 0.3 }, &[0.2, -0.1, 0.4], 5, 4, 9);
        let (_, b) = draw(Proposal::Mixture { gaussian_share: 0.25, std: 0.3 }, &[0.2, -0.1, 0.4], 5, 4, 9);
        assert_eq!(a, b);
        // With M = 1 the single action is uniform and so is its density.
        let (_, one) = draw(Proposal::Mixture { gaussian_share: 0.5, std: 0.3 }, &[0.0; 3], 2, 1, 0);
        assert!(one.iter().all(|&l| (l as f64 + 3.0 * std::f64::consts::LN_2).abs() < 1e-6), "{one:?}");
    }

    #[test]
    fn constant_q_gives_the_exact_integral_under_the_uniform_proposal() {
        // Q ≡ q0 on [-1, 1]^d: V = τ log(2^d e^{q0/τ}) = q0 + τ d log 2, for any M.
        let (q0, tau, d) = (1.7f32, 0.5f32, 6);
        for m in [1, 10, 100] {
            let (_, log_q) = draw(Proposal::Uniform, &[0.0; 6], 3, m, 0);
            let q = DMatrix::from_element(1, 3 * m, q0);
            let v = estimate(&q, m, &log_q, tau, None);
            for &x in v.iter() {
                assert!((x - (q0 + tau * d as f32 * std::f32::consts::LN_2)).abs() < 1e-5, "M = {m}: {x}");
            }
        }
    }

    #[test]
    fn the_mixture_density_is_normalised_on_the_box() {
        // Q ≡ 0: E[Ẑ] = E[(1/M) Σ 1/q(a_i)] = ∫_A da = 2^d exactly when q integrates to 1 over
        // the box, truncation included (centres near and at the edge).
        let (n, m) = (20_000, 10);
        for centre in [[0.0f32, 0.2, -0.4], [0.9, -1.0, 1.0]] {
            let (_, log_q) = draw(MIXTURE, &centre, n, m, 1);
            let v = estimate(&DMatrix::zeros(1, n * m), m, &log_q, 1.0, None);
            let mean_z = v.iter().map(|&x| (x as f64).exp()).sum::<f64>() / n as f64;
            assert!((mean_z / 8.0 - 1.0).abs() < 0.01, "centre {centre:?}: E[Ẑ] = {mean_z}, expected 8");
        }
        assert_eq!(MIXTURE.gaussian_count(10), 5);
        assert_eq!(MIXTURE.gaussian_count(1), 0);
        assert!(Proposal::Mixture { gaussian_share: 1.0, std: 0.3 }.validate().unwrap_err().contains("gaussian_share"));
        assert!(Proposal::Mixture { gaussian_share: 0.5, std: 0.0 }.validate().unwrap_err().contains("std"));
    }

    #[test]
    fn linear_q_matches_its_closed_form_integral() {
        // Q(a) = c Σ a_k: Z = (2τ sinh(c/τ)/c)^d, and E[exp(V̂/τ)] = Z for every M and proposal.
        let (c, tau, d, m, n) = (1.5f64, 1.0f64, 3usize, 16usize, 4000usize);
        let exact_z = (2.0 * tau * (c / tau).sinh() / c).powi(d as i32);
        for proposal in [Proposal::Uniform, MIXTURE] {
            let (input, log_q) = draw(proposal, &[0.5, 0.5, 0.5], n, m, 0);
            let q = DMatrix::from_fn(1, n * m, |_, col| (c as f32) * input.column(col).rows(2, d).sum());
            let mut w = DMatrix::zeros(1, n * m);
            let v = estimate(&q, m, &log_q, tau as f32, Some(&mut w));
            let mean_z = v.iter().map(|&x| (x as f64 / tau).exp()).sum::<f64>() / n as f64;
            assert!((mean_z / exact_z - 1.0).abs() < 0.02, "{proposal:?}: E[Ẑ] = {mean_z}, Z = {exact_z}");
            // Biased low: the mean of V̂ lies under V = τ log Z.
            let mean_v = v.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
            assert!(mean_v < tau * exact_z.ln());
            // The weights of each state sum to one.
            for j in 0..10 {
                let s: f32 = (0..m).map(|i| w[j * m + i]).sum();
                assert!((s - 1.0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn the_mixture_finds_a_sharp_peak_the_uniform_proposal_misses() {
        // Q(a) = −κ |a − μ|² peaks at μ; Z = Π_k ∫ exp(−κ (a − μ_k)²) da over [−1, 1] (τ = 1).
        let (kappa, d, m, n) = (40.0f64, 3usize, 10usize, 2000usize);
        let mu = [0.3f32, -0.5, 0.1];
        let s = (2.0 * kappa).sqrt();
        let exact_v: f64 = mu
            .iter()
            .map(|&u| {
                let u = u as f64;
                ((std::f64::consts::PI / kappa).sqrt() * (normal_cdf((1.0 - u) * s) - normal_cdf((-1.0 - u) * s))).ln()
            })
            .sum();
        let error = |proposal: Proposal| {
            let (input, log_q) = draw(proposal, &mu, n, m, 2);
            let q = DMatrix::from_fn(1, n * m, |_, col| {
                -(kappa as f32) * (0..d).map(|k| (input[(2 + k, col)] - mu[k]).powi(2)).sum::<f32>()
            });
            let v = estimate(&q, m, &log_q, 1.0, None);
            v.iter().map(|&x| (x as f64 - exact_v).abs()).sum::<f64>() / n as f64
        };
        let (uniform, mixture) = (error(Proposal::Uniform), error(MIXTURE));
        assert!(mixture < uniform / 4.0, "mean |V̂ − V|: uniform {uniform}, mixture {mixture}");
    }
}
