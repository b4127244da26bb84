//! Weight initialisation schemes, drawn from a caller-supplied RNG so that a seed fixes every bit.
//!
//! Values are drawn in PyTorch's order: the weight row by row as PyTorch stores it (`[out, in]`, row-major), then
//! the bias. The RNG is not PyTorch's, so the numbers differ from PyTorch's; the distributions are the same.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// How a dense layer's weight and bias are initialised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Init {
    /// PyTorch's `nn.Linear` default: `kaiming_uniform_(a = sqrt(5))` for the weight, which is
    /// `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`, and the same bound for the bias.
    TorchDefault,
    /// Xavier/Glorot uniform: weight `U(-b, b)` with `b = sqrt(6 / (fan_in + fan_out))`, bias 0.
    XavierUniform,
}

impl Init {
    /// The bounds `(weight_bound, bias_bound)` of the uniform distributions for a `fan_in -> fan_out` layer.
    pub fn bounds(self, fan_in: usize, fan_out: usize) -> (f32, f32) {
        match self {
            Init::TorchDefault => {
                let b = 1.0 / (fan_in as f64).sqrt();
                (b as f32, b as f32)
            }
            Init::XavierUniform => ((6.0 / (fan_in + fan_out) as f64).sqrt() as f32, 0.0),
        }
    }

    /// A fresh `(weight [fan_out x fan_in], bias [fan_out])` pair.
    pub fn sample(self, fan_in: usize, fan_out: usize, rng: &mut impl Rng) -> (DMatrix<f32>, DVector<f32>) {
        let (wb, bb) = self.bounds(fan_in, fan_out);
        let mut weight = DMatrix::zeros(fan_out, fan_in);
        for i in 0..fan_out {
            for j in 0..fan_in {
                weight[(i, j)] = uniform(wb, rng);
            }
        }
        let bias = DVector::from_fn(fan_out, |_, _| if bb > 0.0 { uniform(bb, rng) } else { 0.0 });
        (weight, bias)
    }
}

fn uniform(bound: f32, rng: &mut impl Rng) -> f32 {
    rng.gen_range(-bound..bound)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn stats(x: &[f32]) -> (f32, f32, f64, f64) {
        let min = x.iter().cloned().fold(f32::INFINITY, f32::min);
        let max = x.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let mean = x.iter().map(|&v| v as f64).sum::<f64>() / x.len() as f64;
        let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / x.len() as f64;
        (min, max, mean, var)
    }

    #[test]
    fn torch_default_is_uniform_in_one_over_sqrt_fan_in() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let (w, b) = Init::TorchDefault.sample(256, 300, &mut rng);
        let bound = 1.0 / 16.0;
        let (min, max, mean, var) = stats(w.as_slice());
        assert!(min >= -bound && max < bound);
        assert!(min < -0.99 * bound && max > 0.99 * bound, "{min} {max}");
        assert!(mean.abs() < 1e-3);
        let uniform_var = (2.0 * bound as f64).powi(2) / 12.0;
        assert!((var / uniform_var - 1.0).abs() < 0.02, "{var} vs {uniform_var}");
        let (min, max, _, _) = stats(b.as_slice());
        assert!(min >= -bound && max < bound && max - min > bound);
    }

    #[test]
    fn xavier_uniform_bounds_and_zero_bias() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (w, b) = Init::XavierUniform.sample(23, 256, &mut rng);
        let bound = (6.0f64 / (23.0 + 256.0)).sqrt() as f32;
        let (min, max, mean, var) = stats(w.as_slice());
        assert!(min >= -bound && max < bound);
        assert!(min < -0.98 * bound && max > 0.98 * bound);
        assert!(mean.abs() < 3e-3);
        let uniform_var = (2.0 * bound as f64).powi(2) / 12.0;
        assert!((var / uniform_var - 1.0).abs() < 0.05);
        assert!(b.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn same_seed_same_bits_and_row_major_draw_order() {
        let a = Init::TorchDefault.sample(5, 3, &mut ChaCha8Rng::seed_from_u64(7));
        let b = Init::TorchDefault.sample(5, 3, &mut ChaCha8Rng::seed_from_u64(7));
        assert_eq!(a, b);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let first = uniform(1.0 / 5f32.sqrt(), &mut rng);
        let second = uniform(1.0 / 5f32.sqrt(), &mut rng);
        assert_eq!(a.0[(0, 0)], first);
        assert_eq!(a.0[(0, 1)], second);
    }
}
