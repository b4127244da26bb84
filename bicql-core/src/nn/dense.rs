//! A fully connected layer `y = f(W x + b)` on `features x batch` blocks, with its backward pass.
//!
//! A batch is a column-major `features x batch` matrix: one sample is one contiguous column, and any run of
//! samples is one contiguous slice. That is why the block functions here take plain slices: the MLP can hand a
//! sub-range of the batch to a rayon thread without copying (see `mlp.rs`). For the GEMMs the layout makes no
//! difference (the three products, `W X`, `Wᵀ δ`, `δ Xᵀ`, are the same operand forms as in a batch-major layout,
//! just with roles swapped), and the bias add and bias-gradient sum become contiguous vector operations.

use super::activation::Activation;
use super::gemm::{gemm_with, Op, Parallelism};
use super::init::Init;
use nalgebra::{DMatrix, DMatrixView, DMatrixViewMut, DVector};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Whether a backward pass overwrites the gradient buffers or adds to them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GradMode {
    /// `grad = dL/dθ` of this pass.
    Overwrite,
    /// `grad += dL/dθ` of this pass (several losses or several batches into one step).
    Accumulate,
    /// No parameter gradients (`grad` is left as it is): only `dL/dx` is wanted, as when a loss is
    /// differentiated through a network it does not train (SAC's actor loss through the critics).
    /// Saves the weight-gradient GEMMs, a third of a backward pass.
    Skip,
}

/// Weight `[out x in]` (PyTorch's orientation) and bias `[out]` of a dense layer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    /// `out x in`; `y = W x + b`.
    pub weight: DMatrix<f32>,
    /// `out`.
    pub bias: DVector<f32>,
}

/// Gradients with the shapes of a [`Dense`]'s parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseGrads {
    /// `dL/dW`, `out x in`.
    pub weight: DMatrix<f32>,
    /// `dL/db`, `out`.
    pub bias: DVector<f32>,
}

impl DenseGrads {
    /// Zero gradients for a `fan_in -> fan_out` layer.
    pub fn zeros(fan_in: usize, fan_out: usize) -> Self {
        DenseGrads { weight: DMatrix::zeros(fan_out, fan_in), bias: DVector::zeros(fan_out) }
    }
}

impl Dense {
    /// A `fan_in -> fan_out` layer initialised with `init` from `rng`.
    ///
    /// ```
    /// use bicql_core::nn::{Dense, Init};
    /// use rand::SeedableRng;
    /// let layer = Dense::new(17, 256, Init::TorchDefault, &mut rand_chacha::ChaCha8Rng::seed_from_u64(0));
    /// assert_eq!(layer.weight.shape(), (256, 17));
    /// ```
    pub fn new(fan_in: usize, fan_out: usize, init: Init, rng: &mut impl Rng) -> Self {
        let (weight, bias) = init.sample(fan_in, fan_out, rng);
        Dense { weight, bias }
    }

    /// Input width.
    pub fn fan_in(&self) -> usize {
        self.weight.ncols()
    }

    /// Output width.
    pub fn fan_out(&self) -> usize {
        self.weight.nrows()
    }

    /// `y = f(W x + b)` for `x: in x batch` into the preallocated `y: out x batch`.
    ///
    /// # Panics
    /// If the buffers' shapes do not fit the layer (a programmer error).
    pub fn forward(&self, x: &DMatrix<f32>, activation: Activation, y: &mut DMatrix<f32>) {
        assert_eq!(x.nrows(), self.fan_in(), "Dense::forward: input rows");
        assert_eq!(y.shape(), (self.fan_out(), x.ncols()), "Dense::forward: output shape");
        self.forward_block(x.as_slice(), y.as_mut_slice(), activation, Parallelism::Auto);
    }

    /// Backward through `y = f(W x + b)`.
    ///
    /// On entry `delta` holds `dL/dy` (`out x batch`); on return it holds `dL/dz` with `z = W x + b`. Parameter
    /// gradients go to `grads` (overwritten or accumulated per `mode`); `dL/dx` to `input_grad` when given.
    ///
    /// # Panics
    /// If the buffers' shapes do not fit the layer (a programmer error).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        x: &DMatrix<f32>,
        y: &DMatrix<f32>,
        activation: Activation,
        delta: &mut DMatrix<f32>,
        grads: &mut DenseGrads,
        mode: GradMode,
        input_grad: Option<&mut DMatrix<f32>>,
    ) {
        let batch = x.ncols();
        assert_eq!(x.nrows(), self.fan_in(), "Dense::backward: input rows");
        assert_eq!(y.shape(), (self.fan_out(), batch), "Dense::backward: output shape");
        assert_eq!(delta.shape(), y.shape(), "Dense::backward: delta shape");
        assert_eq!(grads.weight.shape(), self.weight.shape(), "Dense::backward: weight grad shape");
        assert_eq!(grads.bias.len(), self.bias.len(), "Dense::backward: bias grad shape");
        if let Some(dx) = &input_grad {
            assert_eq!(dx.shape(), x.shape(), "Dense::backward: input grad shape");
        }
        self.backward_block(
            x.as_slice(),
            y.as_slice(),
            activation,
            delta.as_mut_slice(),
            (mode != GradMode::Skip).then_some((grads, mode)),
            input_grad.map(|dx| dx.as_mut_slice()),
            Parallelism::Auto,
        );
    }

    /// [`Dense::forward`] on raw column-major blocks (`x.len() = in * batch`, `y.len() = out * batch`).
    pub(crate) fn forward_block(&self, x: &[f32], y: &mut [f32], activation: Activation, par: Parallelism) {
        let batch = x.len() / self.fan_in();
        let x = DMatrixView::from_slice(x, self.fan_in(), batch);
        let mut y_view = DMatrixViewMut::from_slice(y, self.fan_out(), batch);
        gemm_with(1.0, &self.weight, Op::Id, &x, Op::Id, 0.0, &mut y_view, par);
        activation.add_bias_and_apply(y, self.bias.as_slice());
    }

    /// [`Dense::backward`] on raw column-major blocks.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_block(
        &self,
        x: &[f32],
        y: &[f32],
        activation: Activation,
        delta: &mut [f32],
        mut grads: Option<(&mut DenseGrads, GradMode)>,
        input_grad: Option<&mut [f32]>,
        par: Parallelism,
    ) {
        let batch = x.len() / self.fan_in();
        if let Some((g, GradMode::Overwrite)) = &mut grads {
            g.bias.fill(0.0);
        }
        let bias_grad = grads.as_mut().map(|(g, _)| g.bias.as_mut_slice());
        activation.backward_and_sum_bias(delta, y, self.fan_out(), bias_grad);
        let x = DMatrixView::from_slice(x, self.fan_in(), batch);
        let delta_slice: &[f32] = delta;
        let delta = DMatrixView::from_slice(delta_slice, self.fan_out(), batch);
        if let Some((g, mode)) = grads {
            let beta = if mode == GradMode::Accumulate { 1.0 } else { 0.0 };
            // dW = δ xᵀ (the batch is the inner dimension of this product).
            gemm_with(1.0, &delta, Op::Id, &x, Op::Tr, beta, &mut g.weight, par);
        }
        if let Some(dx) = input_grad {
            if self.fan_out() == 1 {
                // dx = Wᵀ δ is an outer product here (a critic's or a reward's output layer): by hand, one
                // product per element as the GEMM crate computes it (same bits), which ran this k = 1 shape at
                // ~5 GFLOP/s.
                outer_product(self.weight.as_slice(), delta_slice, dx);
            } else {
                // dx = Wᵀ δ.
                let mut dx = DMatrixViewMut::from_slice(dx, self.fan_in(), batch);
                gemm_with(1.0, &self.weight, Op::Tr, &delta, Op::Id, 0.0, &mut dx, par);
            }
        }
    }
}

/// `out[:, j] = w * delta[j]` (column-major, `out.len() = w.len() * delta.len()`): each element one rounded product
/// `w_i δ_j`, signed zeros included, as the GEMM crate gives for `k = 1` (checked bit for bit in the tests).
fn outer_product(w: &[f32], delta: &[f32], out: &mut [f32]) {
    debug_assert_eq!(out.len(), w.len() * delta.len());
    super::simd::vectorized(
        #[inline(always)]
        || {
            for (column, &d) in out.chunks_exact_mut(w.len()).zip(delta) {
                for (o, &wi) in column.iter_mut().zip(w) {
                    *o = wi * d;
                }
            }
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// The hand-written outer product gives the GEMM crate's bits, signed zeros included.
    #[test]
    fn outer_product_has_the_gemm_bits() {
        for (rows, columns) in [(37, 29), (256, 256)] {
            let w: Vec<f32> =
                (0..rows).map(|i| if i % 5 == 0 { -0.0 } else { (i as f32 * 0.731).sin() * 3.0 }).collect();
            let delta: Vec<f32> = (0..columns)
                .map(|j| {
                    if j % 3 == 0 {
                        0.0
                    } else if j % 7 == 0 {
                        -0.0
                    } else {
                        (j as f32).cos() / 7.0
                    }
                })
                .collect();
            let mut by_hand = vec![f32::NAN; rows * columns];
            outer_product(&w, &delta, &mut by_hand);
            let w_row = DMatrix::from_row_slice(1, rows, &w);
            let delta_row = DMatrix::from_row_slice(1, columns, &delta);
            let mut by_gemm = DMatrix::from_element(rows, columns, f32::NAN);
            gemm_with(1.0, &w_row, Op::Tr, &delta_row, Op::Id, 0.0, &mut by_gemm, Parallelism::Serial);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&by_hand), bits(by_gemm.as_slice()), "{rows} x {columns}");
        }
    }
}
