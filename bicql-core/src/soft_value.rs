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

use nalgebra::DMatrix;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Where the `M` actions per state come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Proposal {
    /// Uniform over `[-1, 1]^d`: `log q = −d log 2`.
    Uniform,
}

impl Proposal {
    /// `log q(a|s)` of every action the proposal draws (constant for the uniform one).
    pub fn log_density(&self, act_dim: usize) -> f32 {
        match self {
            Proposal::Uniform => -(act_dim as f32) * std::f32::consts::LN_2,
        }
    }

    /// Writes the critic inputs for `M` proposal actions per state: column `j·M + i` is
    /// `[s_j; a_ji]`, with `states` `obs_dim × B` and `input` `(obs_dim + d) × (B·M)`.
    pub fn fill_inputs(&self, states: &DMatrix<f32>, m: usize, rng: &mut impl Rng, input: &mut DMatrix<f32>) {
        let (o, b) = states.shape();
        let d = input.nrows() - o;
        assert_eq!(input.ncols(), b * m, "proposal inputs: columns");
        for j in 0..b {
            for i in 0..m {
                let mut column = input.column_mut(j * m + i);
                column.rows_mut(0, o).copy_from(&states.column(j));
                match self {
                    Proposal::Uniform => {
                        for k in 0..d {
                            column[o + k] = rng.gen::<f32>() * 2.0 - 1.0;
                        }
                    }
                }
            }
        }
    }
}

/// `V̂` for each state from the critic values of its `M` sampled actions (`q_values` is
/// `1 × (B·M)`, state-major), and optionally the importance weights `w` (same shape).
pub fn estimate(
    q_values: &DMatrix<f32>,
    m: usize,
    log_q: f32,
    temperature: f32,
    mut weights: Option<&mut DMatrix<f32>>,
) -> DMatrix<f32> {
    let b = q_values.len() / m;
    let log_m = (m as f32).ln();
    DMatrix::from_fn(1, b, |_, j| {
        let logits = (0..m).map(|i| q_values[j * m + i] / temperature - log_q);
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

    #[test]
    fn constant_q_gives_the_exact_integral() {
        // Q ≡ q0 on [-1, 1]^d: V = τ log(2^d e^{q0/τ}) = q0 + τ d log 2, for any M.
        let (q0, tau, d) = (1.7f32, 0.5f32, 6);
        for m in [1, 10, 100] {
            let q = DMatrix::from_element(1, 3 * m, q0);
            let v = estimate(&q, m, Proposal::Uniform.log_density(d), tau, None);
            for &x in v.iter() {
                assert!((x - (q0 + tau * d as f32 * std::f32::consts::LN_2)).abs() < 1e-5, "M = {m}: {x}");
            }
        }
    }

    #[test]
    fn linear_q_matches_its_closed_form_integral() {
        // Q(a) = c Σ a_k: Z = (2τ sinh(c/τ)/c)^d, and E[exp(V̂/τ)] = Z for every M.
        let (c, tau, d, m) = (1.5f64, 1.0f64, 3usize, 16usize);
        let exact_z = (2.0 * tau * (c / tau).sinh() / c).powi(d as i32);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let states = DMatrix::<f32>::zeros(2, 4000);
        let mut input = DMatrix::<f32>::zeros(2 + d, 4000 * m);
        Proposal::Uniform.fill_inputs(&states, m, &mut rng, &mut input);
        let q = DMatrix::from_fn(1, 4000 * m, |_, col| (c as f32) * input.column(col).rows(2, d).sum());
        let mut w = DMatrix::zeros(1, 4000 * m);
        let v = estimate(&q, m, Proposal::Uniform.log_density(d), tau as f32, Some(&mut w));
        let mean_z = v.iter().map(|&x| (x as f64 / tau).exp()).sum::<f64>() / 4000.0;
        assert!((mean_z / exact_z - 1.0).abs() < 0.02, "E[Ẑ] = {mean_z}, Z = {exact_z}");
        // Biased low: the mean of V̂ lies under V = τ log Z.
        let mean_v = v.iter().map(|&x| x as f64).sum::<f64>() / 4000.0;
        assert!(mean_v < tau * exact_z.ln());
        // The weights of each state sum to one.
        for j in 0..10 {
            let s: f32 = (0..m).map(|i| w[j * m + i]).sum();
            assert!((s - 1.0).abs() < 1e-5);
        }
        // The states were copied into every one of their M columns.
        assert!(input.rows(0, 2).iter().all(|&x| x == 0.0));
        assert!(input.rows(2, d).iter().all(|&x| (-1.0..1.0).contains(&x)));
    }
}
