//! Adam with PyTorch's exact update rule, checkpointable state, and the Polyak (soft) target-network update.
//!
//! PyTorch's single-tensor Adam (`torch.optim.Adam`, `foreach=False`, no weight decay, no amsgrad), step `t`:
//! ```text
//! m = m.lerp(g, 1 - beta1)                 # m + (1 - beta1) (g - m)
//! v = beta2 v + (1 - beta2) g²
//! step_size = lr / (1 - beta1^t)           # in f64, as Python computes it
//! denom = sqrt(v) / sqrt(1 - beta2^t) + eps
//! p = p - step_size * m / denom
//! ```
//! i.e. `eps` is added after the square root of the bias-corrected `v`. The element-wise operations are done in
//! f32 in that order, the bias corrections in f64 and then rounded, as PyTorch does for f32 parameters on the CPU.

use super::error::NnError;
use super::mlp::{Mlp, MlpGrads};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The smallest unit of parallel work in [`Adam::step`], in parameters.
const MIN_ADAM_PIECE: usize = 4096;

/// Adam's hyperparameters; `Default` is PyTorch's defaults with the project's learning rate 3e-4.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first-moment average.
    pub beta1: f64,
    /// Decay of the second-moment average.
    pub beta2: f64,
    /// Added to the denominator after the square root.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig { lr: 3e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

/// An Adam optimiser for one parameter set; serialise it (serde) to checkpoint and resume training exactly.
///
/// ```
/// use bicql_core::nn::{Adam, AdamConfig};
/// let mut param = vec![1.0f32, -2.0];
/// let mut adam = Adam::new(AdamConfig { lr: 0.1, ..AdamConfig::default() });
/// adam.step([param.as_mut_slice()], [[0.5f32, -0.5].as_slice()]).unwrap();
/// // The first step moves each parameter by about lr against the sign of its gradient.
/// assert!((param[0] - 0.9).abs() < 1e-6 && (param[1] + 1.9).abs() < 1e-6);
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// Hyperparameters (may be changed between steps, e.g. for a learning-rate schedule).
    pub config: AdamConfig,
    step: u64,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl Adam {
    /// An optimiser that has taken no step; its moment buffers are created on the first step.
    pub fn new(config: AdamConfig) -> Self {
        Adam { config, step: 0, m: Vec::new(), v: Vec::new() }
    }

    /// Steps taken so far (PyTorch's `state["step"]`).
    pub fn steps_taken(&self) -> u64 {
        self.step
    }

    /// One update of `params` from `grads`, tensor by tensor in matching order.
    ///
    /// Fails, changing nothing, if the tensors' number or sizes differ from the grads' or from earlier steps'
    /// (e.g. a checkpoint of another network).
    pub fn step<'a, 'b>(
        &mut self,
        params: impl IntoIterator<Item = &'a mut [f32]>,
        grads: impl IntoIterator<Item = &'b [f32]>,
    ) -> Result<(), NnError> {
        let mut params: Vec<&mut [f32]> = params.into_iter().collect();
        let grads: Vec<&[f32]> = grads.into_iter().collect();
        if params.len() != grads.len() {
            return Err(NnError::StateMismatch(format!(
                "{} parameter tensors but {} gradients",
                params.len(),
                grads.len()
            )));
        }
        for (i, (p, g)) in params.iter().zip(&grads).enumerate() {
            if p.len() != g.len() {
                return Err(NnError::StateMismatch(format!(
                    "tensor {i}: {} parameters but {} gradients",
                    p.len(),
                    g.len()
                )));
            }
        }
        self.check_state(params.iter().map(|p| p.len()))?;
        self.step += 1;
        let c = self.coefficients();
        // Adam is memory-bound (four streams per parameter), so it runs in pieces on the ambient pool: each core
        // brings its own cache and bandwidth. About one piece per thread: finer pieces were measured to cost more
        // in scheduling than they gain (in a training step, median 101 us with 16 k pieces, 46-57 us with 36 k).
        let total: usize = grads.iter().map(|g| g.len()).sum();
        let piece = total.div_ceil(super::threads::available()).max(MIN_ADAM_PIECE);
        let mut pieces = Vec::new();
        for (((p, g), m), v) in params.iter_mut().zip(&grads).zip(&mut self.m).zip(&mut self.v) {
            let parts = p.chunks_mut(piece).zip(g.chunks(piece)).zip(m.chunks_mut(piece)).zip(v.chunks_mut(piece));
            pieces.extend(parts.map(|(((p, g), m), v)| (p, g, m, v)));
        }
        pieces.into_par_iter().for_each(|(p, g, m, v)| {
            super::simd::vectorized(
                #[inline(always)]
                || update(p, g, m, v, &c),
            );
        });
        Ok(())
    }

    /// One update of `net` from `grads` (see [`Adam::step`]).
    pub fn step_mlp(&mut self, net: &mut Mlp, grads: &MlpGrads) -> Result<(), NnError> {
        self.step(net.params_mut(), grads.tensors())
    }

    /// Creates zero moments on the first step; afterwards requires the same tensor sizes.
    fn check_state(&mut self, sizes: impl Iterator<Item = usize>) -> Result<(), NnError> {
        let sizes: Vec<usize> = sizes.collect();
        if self.m.is_empty() && self.step == 0 {
            self.m = sizes.iter().map(|&n| vec![0.0; n]).collect();
            self.v = self.m.clone();
            return Ok(());
        }
        let have: Vec<usize> = self.m.iter().map(Vec::len).collect();
        if have != sizes || self.v.iter().map(Vec::len).ne(sizes.iter().copied()) {
            return Err(NnError::StateMismatch(format!(
                "state holds tensors of sizes {have:?}, parameters are {sizes:?}"
            )));
        }
        Ok(())
    }

    fn coefficients(&self) -> Coefficients {
        let AdamConfig { lr, beta1, beta2, eps } = self.config;
        let t = self.step as i32;
        let bias_correction1 = 1.0 - beta1.powi(t);
        let bias_correction2 = 1.0 - beta2.powi(t);
        Coefficients {
            one_minus_beta1: (1.0 - beta1) as f32,
            beta2: beta2 as f32,
            one_minus_beta2: (1.0 - beta2) as f32,
            step_size: (lr / bias_correction1) as f32,
            bias_correction2_sqrt: bias_correction2.sqrt() as f32,
            eps: eps as f32,
        }
    }
}

/// The per-step scalars, rounded to f32 once.
struct Coefficients {
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    step_size: f32,
    bias_correction2_sqrt: f32,
    eps: f32,
}

#[inline(always)]
fn update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &Coefficients) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        // torch.lerp for weight < 0.5: self + weight * (end - self).
        *m += c.one_minus_beta1 * (g - *m);
        *v = *v * c.beta2 + c.one_minus_beta2 * g * g;
        let denom = v.sqrt() / c.bias_correction2_sqrt + c.eps;
        *p += -c.step_size * (*m / denom);
    }
}

/// Polyak averaging of a target network: `target = tau * source + (1 - tau) * target`, tensor by tensor.
///
/// # Panics
/// If the two networks have different shapes (a programmer error).
///
/// ```
/// use bicql_core::nn::{soft_update, Activation, Init, Mlp};
/// use rand::SeedableRng;
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
/// let q = Mlp::new(&[4, 8, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
/// let mut q_target = q.clone();
/// q_target.layers[0].bias[0] += 1.0;
/// soft_update(&mut q_target, &q, 0.25);
/// assert!((q_target.layers[0].bias[0] - q.layers[0].bias[0] - 0.75).abs() < 1e-6);
/// ```
pub fn soft_update(target: &mut Mlp, source: &Mlp, tau: f32) {
    assert_eq!(target.sizes(), source.sizes(), "soft_update: networks of different shapes");
    super::simd::vectorized(
        #[inline(always)]
        || {
            for (t, s) in target.params_mut().zip(source.params()) {
                for (t, &s) in t.iter_mut().zip(s) {
                    *t = tau * s + (1.0 - tau) * *t;
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference values: PyTorch's formula evaluated in f64 by hand (python3):
    /// `m += (1-b1)(g-m); v = b2 v + (1-b2) g²; p -= lr/(1-b1^t) * m / (sqrt(v)/sqrt(1-b2^t) + eps)`.
    #[test]
    fn matches_pytorch_formula_for_three_steps() {
        // p0 = [0.5, -1.0, 2.0, 0.0], grads per step below, lr = 1e-2, betas (0.9, 0.999), eps 1e-8.
        let mut p = vec![0.5f32, -1.0, 2.0, 0.0];
        let grads = [[0.1f32, -0.2, 3.0, 0.0], [0.3, 0.1, -1.0, 1e-3], [-0.5, 0.2, 0.5, 1e-3]];
        let mut adam = Adam::new(AdamConfig { lr: 1e-2, ..AdamConfig::default() });
        let want = [
            [0.4900000009999999f64, -0.9900000005, 1.9900000000333333, 0.0],
            [0.480822190220559, -0.9873366302718677, 1.985997814331691, -0.007441263026631013],
            [0.4824313332095783, -0.9900635980238934, 1.981943560318633, -0.016025783472095354],
        ];
        for (g, want) in grads.iter().zip(want) {
            adam.step([p.as_mut_slice()], [g.as_slice()]).unwrap();
            for (x, w) in p.iter().zip(want) {
                assert!((*x as f64 - w).abs() < 2e-6, "{p:?} vs {want:?}");
            }
        }
        assert_eq!(adam.steps_taken(), 3);
    }

    #[test]
    fn checkpoint_resume_is_bit_exact() {
        let grads = |k: usize| -> Vec<f32> { (0..5).map(|i| ((i * 7 + k * 3) % 11) as f32 * 0.1 - 0.5).collect() };
        let mut p = vec![0.1f32; 5];
        let mut adam = Adam::new(AdamConfig::default());
        for k in 0..3 {
            adam.step([p.as_mut_slice()], [grads(k).as_slice()]).unwrap();
        }
        let saved = serde_json::to_string(&adam).unwrap();
        let saved_p = p.clone();
        for k in 3..6 {
            adam.step([p.as_mut_slice()], [grads(k).as_slice()]).unwrap();
        }
        let mut resumed: Adam = serde_json::from_str(&saved).unwrap();
        let mut q = saved_p;
        for k in 3..6 {
            resumed.step([q.as_mut_slice()], [grads(k).as_slice()]).unwrap();
        }
        assert_eq!(p, q);
        assert_eq!(resumed, adam);
    }

    #[test]
    fn mismatched_state_is_an_error_and_changes_nothing() {
        let mut adam = Adam::new(AdamConfig::default());
        let mut p = vec![1.0f32; 3];
        adam.step([p.as_mut_slice()], [[1.0f32; 3].as_slice()]).unwrap();
        let before = (adam.clone(), p.clone());
        let mut other = vec![1.0f32; 4];
        assert!(adam.step([other.as_mut_slice()], [[1.0f32; 4].as_slice()]).is_err());
        assert!(adam.step([p.as_mut_slice()], [[1.0f32; 2].as_slice()]).is_err());
        assert_eq!((adam, p), before);
    }

    #[test]
    fn soft_update_moves_by_tau() {
        use crate::nn::{Activation, Init};
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let source =
            Mlp::new(&[2, 3, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
        let mut target =
            Mlp::new(&[2, 3, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
        let before = target.clone();
        soft_update(&mut target, &source, 0.25);
        let w = |n: &Mlp| n.layers[0].weight[(1, 0)];
        assert!((w(&target) - (0.25 * w(&source) + 0.75 * w(&before))).abs() < 1e-7);
    }
}
