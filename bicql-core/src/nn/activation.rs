//! Element-wise activations, fused with the bias add (forward) and the bias-gradient sum (backward).
//!
//! Both passes walk a `features x batch` column-major block one sample (column) at a time, so the bias vector and
//! the bias gradient stay in registers/L1 while the block streams through once.

use serde::{Deserialize, Serialize};

/// The non-linearity applied after a dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// `f(z) = z`.
    Identity,
    /// `f(z) = max(z, 0)`.
    Relu,
    /// `f(z) = tanh(z)`.
    Tanh,
}

impl Activation {
    /// `f(z)` for one value (reference implementation, also used in tests).
    pub fn apply(self, z: f32) -> f32 {
        match self {
            Activation::Identity => z,
            Activation::Relu => z.max(0.0),
            Activation::Tanh => z.tanh(),
        }
    }

    /// `f'(z)` expressed through the output `y = f(z)` (all three allow it, so backward needs only outputs).
    pub fn derivative_from_output(self, y: f32) -> f32 {
        match self {
            Activation::Identity => 1.0,
            Activation::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Activation::Tanh => 1.0 - y * y,
        }
    }

    /// In place over a column-major block with `bias.len()` rows: `y[:, j] = f(y[:, j] + bias)`.
    pub(crate) fn add_bias_and_apply(self, block: &mut [f32], bias: &[f32]) {
        super::simd::vectorized(
            #[inline(always)]
            || self.add_bias_and_apply_inline(block, bias),
        )
    }

    #[inline(always)]
    fn add_bias_and_apply_inline(self, block: &mut [f32], bias: &[f32]) {
        let rows = bias.len();
        debug_assert_eq!(block.len() % rows.max(1), 0);
        for column in block.chunks_exact_mut(rows) {
            match self {
                Activation::Identity => column.iter_mut().zip(bias).for_each(|(y, b)| *y += b),
                Activation::Relu => column.iter_mut().zip(bias).for_each(|(y, b)| *y = (*y + b).max(0.0)),
                Activation::Tanh => column.iter_mut().zip(bias).for_each(|(y, b)| *y = (*y + b).tanh()),
            }
        }
    }

    /// In place over a column-major block: `delta *= f'(z)` (from outputs `y`), and `bias_grad += row sums of delta`.
    /// `bias_grad: None` skips the bias gradient (a pass that wants only the input gradient).
    pub(crate) fn backward_and_sum_bias(
        self,
        delta: &mut [f32],
        output: &[f32],
        rows: usize,
        bias_grad: Option<&mut [f32]>,
    ) {
        super::simd::vectorized(
            #[inline(always)]
            || self.backward_and_sum_bias_inline(delta, output, rows, bias_grad),
        )
    }

    #[inline(always)]
    fn backward_and_sum_bias_inline(
        self,
        delta: &mut [f32],
        output: &[f32],
        rows: usize,
        mut bias_grad: Option<&mut [f32]>,
    ) {
        debug_assert_eq!(delta.len(), output.len());
        debug_assert!(bias_grad.as_ref().is_none_or(|b| b.len() == rows));
        for (d_col, y_col) in delta.chunks_exact_mut(rows).zip(output.chunks_exact(rows)) {
            match self {
                Activation::Identity => {}
                // A select, not a branch: the sign pattern is random, so a branch mispredicts half the time
                // (measured: 3x slower backward pass).
                Activation::Relu => d_col.iter_mut().zip(y_col).for_each(|(d, &y)| *d = if y > 0.0 { *d } else { 0.0 }),
                Activation::Tanh => d_col.iter_mut().zip(y_col).for_each(|(d, &y)| *d *= 1.0 - y * y),
            }
            if let Some(bias_grad) = bias_grad.as_deref_mut() {
                bias_grad.iter_mut().zip(d_col.iter()).for_each(|(g, d)| *g += d);
            }
        }
    }
}
