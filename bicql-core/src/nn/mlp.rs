//! A multi-layer perceptron: dense layers with one activation between them and one at the output.
//!
//! The network ([`Mlp`]) holds only parameters. What one forward pass leaves for its backward pass lives in an
//! [`MlpTape`], and gradients in [`MlpGrads`]; so one network can be run on several batches in one training step
//! (e.g. `Q(s, a)` on 256 rows and `Q(s, a_i)` on 2560 rows) with one tape each, and their gradients accumulated.
//!
//! Steady state allocates no buffers: a tape's buffers are sized on first use and reallocated only when the batch
//! size (or the network) changes, so keep one tape per call site. (What is still allocated per call is small: a
//! few slice lists here, and the `gemm` crate's packing buffers.)
//!
//! # Threads: the GEMMs are split, not the batch, so every thread count gives the same bits
//!
//! Every pass runs over the whole batch, layer by layer, with the products on the ambient pool
//! ([`Parallelism::Auto`]). The `gemm` crate splits a product's output among the threads and never its sum over
//! `k`, so a product on 2 threads has the bits of the same product on 1 (tested below, and end to end by
//! `a_run_gives_the_same_files_on_one_and_on_two_threads` in `bicql-cli/tests/cli.rs`): a training run gives the
//! same files on any thread count.
//!
//! Until session 32 a batch was cut into one run of samples per thread and the partial weight gradients summed:
//! one fork-join per pass instead of one per GEMM, and faster on 2 threads (23-256-256-1 critic, forward +
//! backward, min / median of 500: batch 256, 434 / 623 µs against 599 / 801 µs; 2,560 rows, 4.25 / 5.06 ms
//! against 5.37 / 6.69 ms), but the sums' order, and with it every result, depended on the thread count. Even
//! cutting the input gradient's columns (no sum over samples) changes bits at small shapes: the crate picks its
//! kernel from the product's shape. Where a step has independent passes (SAC's twin critics, DAC's two
//! discriminator passes) each runs serially on its own thread instead ([`super::threads::serial`]), which is both
//! fast and exact.

use super::activation::Activation;
use super::dense::{Dense, DenseGrads, GradMode};
use super::error::NnError;
use super::gemm::{gemm, Op, Parallelism};
use super::init::Init;
use nalgebra::DMatrix;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// A stack of dense layers, `features x batch` in and out.
///
/// ```
/// use bicql_core::nn::{Activation, Init, Mlp, MlpTape};
/// use nalgebra::DMatrix;
/// use rand::SeedableRng;
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
/// let q = Mlp::new(&[23, 256, 256, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
/// let mut tape = MlpTape::default();
/// let states_actions = DMatrix::<f32>::zeros(23, 256); // one sample per column
/// let values = q.forward(&states_actions, &mut tape);
/// assert_eq!(values.shape(), (1, 256));
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    /// The layers, input side first.
    pub layers: Vec<Dense>,
    /// Applied after every layer but the last.
    pub hidden_activation: Activation,
    /// Applied after the last layer.
    pub output_activation: Activation,
}

/// Gradients with the shapes of an [`Mlp`]'s parameters, layer by layer.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpGrads {
    /// One entry per layer of the network.
    pub layers: Vec<DenseGrads>,
}

/// Which input gradient a backward pass computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputGrad {
    /// Parameters only (the usual case; saves the first layer's `Wᵀ δ` product).
    Skip,
    /// Also `dL/dx`, read afterwards with [`MlpTape::input_grad`] (e.g. `dQ/da` for the SAC actor loss).
    Compute,
}

/// The buffers of one forward/backward pass of an [`Mlp`]: its input, every layer's output and gradient.
#[derive(Clone, Debug, Default)]
pub struct MlpTape {
    input: DMatrix<f32>,
    outputs: Vec<DMatrix<f32>>,
    deltas: Vec<DMatrix<f32>>,
    input_grad: DMatrix<f32>,
    input_grad_valid: bool,
}

impl MlpTape {
    /// The input of the last forward pass, `input_dim x batch`.
    pub fn input(&self) -> &DMatrix<f32> {
        &self.input
    }

    /// The output of the last forward pass, `output_dim x batch`.
    ///
    /// # Panics
    /// Before the first forward pass.
    pub fn output(&self) -> &DMatrix<f32> {
        self.outputs.last().expect("MlpTape::output before any forward pass")
    }

    /// `dL/dx` of the last backward pass run with [`InputGrad::Compute`], `input_dim x batch`.
    pub fn input_grad(&self) -> Option<&DMatrix<f32>> {
        self.input_grad_valid.then_some(&self.input_grad)
    }

    /// Resizes every buffer for `mlp` at `batch`; a no-op when they already fit.
    fn fit(&mut self, mlp: &Mlp, batch: usize) {
        resize(&mut self.input, mlp.input_dim(), batch);
        self.outputs.resize_with(mlp.layers.len(), Default::default);
        self.deltas.resize_with(mlp.layers.len(), Default::default);
        for ((layer, out), delta) in mlp.layers.iter().zip(&mut self.outputs).zip(&mut self.deltas) {
            resize(out, layer.fan_out(), batch);
            resize(delta, layer.fan_out(), batch);
        }
        self.input_grad_valid = false;
    }
}

fn resize(m: &mut DMatrix<f32>, rows: usize, cols: usize) {
    if m.shape() != (rows, cols) {
        *m = DMatrix::zeros(rows, cols);
    }
}

impl Mlp {
    /// A network with layer widths `sizes` (input first, output last), e.g. `[23, 256, 256, 1]`.
    ///
    /// Layers are initialised in order, input side first, each weight then its bias, from `rng`.
    pub fn new(
        sizes: &[usize],
        hidden_activation: Activation,
        output_activation: Activation,
        init: Init,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        if sizes.len() < 2 {
            return Err(NnError::InvalidConfig(format!(
                "an MLP needs at least an input and an output width, got {sizes:?}"
            )));
        }
        if sizes.contains(&0) {
            return Err(NnError::InvalidConfig(format!("layer widths must be positive, got {sizes:?}")));
        }
        let layers = sizes.windows(2).map(|w| Dense::new(w[0], w[1], init, rng)).collect();
        Ok(Mlp { layers, hidden_activation, output_activation })
    }

    /// Width of the input.
    pub fn input_dim(&self) -> usize {
        self.layers[0].fan_in()
    }

    /// Width of the output.
    pub fn output_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].fan_out()
    }

    /// The layer widths, input first (the `sizes` of [`Mlp::new`]).
    pub fn sizes(&self) -> Vec<usize> {
        std::iter::once(self.input_dim()).chain(self.layers.iter().map(Dense::fan_out)).collect()
    }

    /// The activation after layer `i`.
    pub fn activation(&self, i: usize) -> Activation {
        if i + 1 == self.layers.len() {
            self.output_activation
        } else {
            self.hidden_activation
        }
    }

    /// Number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.layers.iter().map(|l| l.weight.len() + l.bias.len()).sum()
    }

    /// Multiply-add flops (`2 m n k`, GEMMs only) of one forward pass over `batch` samples.
    pub fn forward_flops(&self, batch: usize) -> f64 {
        self.layers.iter().map(|l| super::gemm::flops(l.fan_out(), batch, l.fan_in())).sum()
    }

    /// GEMM flops of a backward pass with [`GradMode::Skip`] (the input gradient only): `Wᵀ δ` for every layer.
    pub fn input_grad_flops(&self, batch: usize) -> f64 {
        self.forward_flops(batch)
    }

    /// GEMM flops of one backward pass: `δ xᵀ` for every layer, `Wᵀ δ` for all but the first unless `input_grad`.
    pub fn backward_flops(&self, batch: usize, input_grad: InputGrad) -> f64 {
        let forward = self.forward_flops(batch);
        let first = super::gemm::flops(self.layers[0].fan_out(), batch, self.layers[0].fan_in());
        2.0 * forward - if input_grad == InputGrad::Skip { first } else { 0.0 }
    }

    /// Zeroed gradients for this network.
    pub fn zero_grads(&self) -> MlpGrads {
        MlpGrads { layers: self.layers.iter().map(|l| DenseGrads::zeros(l.fan_in(), l.fan_out())).collect() }
    }

    /// Copies `x` (`input_dim x batch`) into `tape` and runs [`Mlp::forward_tape`].
    ///
    /// # Panics
    /// If `x` does not have `input_dim` rows (a programmer error).
    pub fn forward<'t>(&self, x: &DMatrix<f32>, tape: &'t mut MlpTape) -> &'t DMatrix<f32> {
        assert_eq!(x.nrows(), self.input_dim(), "Mlp::forward: input rows");
        self.input_mut(tape, x.ncols()).copy_from(x);
        self.forward_tape(tape)
    }

    /// The tape's input buffer sized `input_dim x batch`, to be filled in place (e.g. with `[s; a]` columns) before
    /// [`Mlp::forward_tape`]; saves a copy.
    pub fn input_mut<'t>(&self, tape: &'t mut MlpTape, batch: usize) -> &'t mut DMatrix<f32> {
        tape.fit(self, batch);
        &mut tape.input
    }

    /// The forward pass on the input already in `tape`; returns the output (`output_dim x batch`).
    pub fn forward_tape<'t>(&self, tape: &'t mut MlpTape) -> &'t DMatrix<f32> {
        let batch = tape.input.ncols();
        tape.fit(self, batch);
        for (i, layer) in self.layers.iter().enumerate() {
            let (done, rest) = tape.outputs.split_at_mut(i);
            let x = if i == 0 { tape.input.as_slice() } else { done[i - 1].as_slice() };
            layer.forward_block(x, rest[0].as_mut_slice(), self.activation(i), Parallelism::Auto);
        }
        tape.output()
    }

    /// Backward pass of the last forward pass on `tape`, given `d_output = dL/d(output)` (`output_dim x batch`).
    ///
    /// Parameter gradients are written to (or, with [`GradMode::Accumulate`], added to) `grads`; with
    /// [`GradMode::Skip`] `grads` is left as it is and only the input gradient is computed.
    ///
    /// # Panics
    /// If `d_output`'s shape differs from the tape's output, or `grads` is not this network's (programmer errors).
    pub fn backward(
        &self,
        tape: &mut MlpTape,
        d_output: &DMatrix<f32>,
        grads: &mut MlpGrads,
        mode: GradMode,
        input_grad: InputGrad,
    ) {
        assert_eq!(d_output.shape(), tape.output().shape(), "Mlp::backward: d_output shape");
        tape.deltas.last_mut().unwrap().copy_from(d_output);
        self.backward_tape(tape, grads, mode, input_grad);
    }

    /// [`Mlp::backward`] with `dL/d(output)` already written into [`Mlp::output_grad_mut`].
    pub fn backward_tape(&self, tape: &mut MlpTape, grads: &mut MlpGrads, mode: GradMode, input_grad: InputGrad) {
        assert_eq!(grads.layers.len(), self.layers.len(), "Mlp::backward: grads of another network");
        for (g, l) in grads.layers.iter().zip(&self.layers) {
            assert_eq!(g.weight.shape(), l.weight.shape(), "Mlp::backward: grads of another network");
        }
        let dx_wanted = input_grad == InputGrad::Compute;
        if dx_wanted {
            resize(&mut tape.input_grad, self.input_dim(), tape.input.ncols());
        }
        let mut first_dx = dx_wanted.then(|| tape.input_grad.as_mut_slice());
        for (i, layer) in self.layers.iter().enumerate().rev() {
            let x = if i == 0 { tape.input.as_slice() } else { tape.outputs[i - 1].as_slice() };
            let (lower, upper) = tape.deltas.split_at_mut(i);
            let dx = if i == 0 { first_dx.take() } else { Some(lower[i - 1].as_mut_slice()) };
            let target = (mode != GradMode::Skip).then(|| (&mut grads.layers[i], mode));
            let (y, delta) = (tape.outputs[i].as_slice(), upper[0].as_mut_slice());
            layer.backward_block(x, y, self.activation(i), delta, target, dx, Parallelism::Auto);
        }
        tape.input_grad_valid = dx_wanted;
    }

    /// The gradient penalty of WGAN-GP / DAC on the inputs of the last forward pass: adds
    /// `dP/dθ` of `P = weight · mean_j (‖∇ₓ f(x_j)‖ − 1)²` to `grads` and returns `P` and the mean
    /// input-gradient norm. The network must be scalar-valued with ReLU (or identity) hidden layers
    /// and an identity output.
    ///
    /// How, without a second backward pass: with the ReLU masks fixed (their derivative is zero
    /// almost everywhere), `uᵀ ∇ₓ f(x)` for a fixed vector `u` is a linear network
    /// `W_L M_{L-1} W_{L-1} … M_1 W_1 u`, so with `u_j = ∂P/∂g_j` the chain rule gives
    /// `dP/dW_l = Σ_j δ_l(j) t_{l-1}(j)ᵀ`: `δ_l` the ordinary backward deltas of `f` (output gradient 1)
    /// and `t` the forward tangent `t_0 = u`, `t_l = M_l W_l t_{l-1}`. Biases get no gradient (they only
    /// move the masks). Two GEMMs per layer on top of a backward pass.
    ///
    /// Overwrites the tape's deltas and input gradient (a backward pass of `f` itself).
    pub fn input_gradient_penalty(
        &self,
        tape: &mut MlpTape,
        grads: &mut MlpGrads,
        weight: f32,
    ) -> Result<(f64, f64), NnError> {
        self.input_gradient_penalty_of(tape, grads, weight, PenaltyForm::TowardOne)
    }

    /// The one-sided gradient penalty `P = weight · mean_j max(0, ‖∇ₓ f(x_j)‖ − max_norm)²` (a soft
    /// Lipschitz bound: inputs where f is flatter than `max_norm` cost nothing), otherwise as
    /// [`Mlp::input_gradient_penalty`]: adds `dP/dθ` to `grads`, returns `P` and the mean norm.
    ///
    /// ```
    /// use bicql_core::nn::{Activation, Init, Mlp, MlpTape};
    /// use nalgebra::DMatrix;
    /// use rand::SeedableRng;
    /// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    /// let net = Mlp::new(&[3, 8, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    /// let mut tape = MlpTape::default();
    /// let mut grads = net.zero_grads();
    /// net.forward(&DMatrix::from_element(3, 4, 0.5), &mut tape);
    /// // Far above any norm the net has: no penalty, no gradient.
    /// let (penalty, norm) = net.input_gradient_penalty_above(&mut tape, &mut grads, 10.0, 1e6).unwrap();
    /// assert_eq!(penalty, 0.0);
    /// assert!(norm > 0.0 && grads.tensors().all(|t| t.iter().all(|&g| g == 0.0)));
    /// ```
    pub fn input_gradient_penalty_above(
        &self,
        tape: &mut MlpTape,
        grads: &mut MlpGrads,
        weight: f32,
        max_norm: f64,
    ) -> Result<(f64, f64), NnError> {
        self.input_gradient_penalty_of(tape, grads, weight, PenaltyForm::Above(max_norm))
    }

    fn input_gradient_penalty_of(
        &self,
        tape: &mut MlpTape,
        grads: &mut MlpGrads,
        weight: f32,
        form: PenaltyForm,
    ) -> Result<(f64, f64), NnError> {
        if self.output_dim() != 1 || self.output_activation != Activation::Identity {
            return Err(NnError::InvalidConfig("the gradient penalty needs a scalar, identity output".into()));
        }
        if !matches!(self.hidden_activation, Activation::Relu | Activation::Identity) {
            return Err(NnError::InvalidConfig(
                "the gradient penalty is exact for ReLU (piecewise-linear) hidden layers only".into(),
            ));
        }
        let n = tape.input.ncols();
        self.output_grad_mut(tape).fill(1.0);
        self.backward_tape(tape, grads, GradMode::Skip, InputGrad::Compute);
        // u_j = weight/n · 2 (‖g_j‖ − 1) g_j / ‖g_j‖.
        let mut tangent = tape.input_grad.clone();
        let (mut penalty, mut mean_norm) = (0.0f64, 0.0f64);
        for mut g in tangent.column_iter_mut() {
            let norm = (g.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>() + 1e-12).sqrt();
            // The excess over the target norm (0 below a one-sided bound: no penalty, no gradient).
            let excess = match form {
                PenaltyForm::TowardOne => norm - 1.0,
                PenaltyForm::Above(max_norm) => (norm - max_norm).max(0.0),
            };
            penalty += excess.powi(2);
            mean_norm += norm;
            let scale = (weight as f64 / n as f64 * 2.0 * excess / norm) as f32;
            g.iter_mut().for_each(|v| *v *= scale);
        }
        for (l, layer) in self.layers.iter().enumerate() {
            // dW_l += δ_l t_{l-1}ᵀ, then t_l = M_l (W_l t_{l-1}).
            gemm(1.0, &tape.deltas[l], Op::Id, &tangent, Op::Tr, 1.0, &mut grads.layers[l].weight);
            if l + 1 < self.layers.len() {
                let mut next = DMatrix::<f32>::zeros(layer.fan_out(), n);
                gemm(1.0, &layer.weight, Op::Id, &tangent, Op::Id, 0.0, &mut next);
                if self.hidden_activation == Activation::Relu {
                    next.iter_mut().zip(tape.outputs[l].iter()).for_each(|(t, &y)| *t = if y > 0.0 { *t } else { 0.0 });
                }
                tangent = next;
            }
        }
        Ok((weight as f64 * penalty / n as f64, mean_norm / n as f64))
    }

    /// The tape's `dL/d(output)` buffer (`output_dim x batch`), to be filled in place before
    /// [`Mlp::backward_tape`].
    pub fn output_grad_mut<'t>(&self, tape: &'t mut MlpTape) -> &'t mut DMatrix<f32> {
        tape.deltas.last_mut().expect("Mlp::output_grad_mut before any forward pass")
    }
}

/// Which gradient penalty [`Mlp::input_gradient_penalty_of`] takes.
#[derive(Clone, Copy, Debug)]
enum PenaltyForm {
    /// `(‖∇ₓ f‖ − 1)²` (WGAN-GP, DAC).
    TowardOne,
    /// `max(0, ‖∇ₓ f‖ − bound)²`.
    Above(f64),
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Output, input gradient and parameter gradients of one forward/backward pass on a pool of `threads`.
    fn pass(
        net: &Mlp,
        x: &DMatrix<f32>,
        c: &DMatrix<f32>,
        threads: usize,
        mode: GradMode,
    ) -> (DMatrix<f32>, DMatrix<f32>, Vec<f32>) {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut tape = MlpTape::default();
            let mut grads = net.zero_grads();
            grads.tensors_mut().for_each(|t| t.fill(0.5));
            let y = net.forward(x, &mut tape).clone();
            net.backward(&mut tape, c, &mut grads, mode, InputGrad::Compute);
            (y, tape.input_grad().unwrap().clone(), grads.tensors().flatten().copied().collect())
        })
    }

    fn same_bits(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    #[test]
    fn a_pass_has_the_same_bits_on_every_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // A small net (serial GEMMs, runs of samples per thread) and a critic-sized one, whose products are large
        // enough to run on the pool (PARALLEL_MIN_FLOP).
        let nets = [
            Mlp::new(&[7, 40, 33, 3], Activation::Relu, Activation::Tanh, Init::TorchDefault, &mut rng).unwrap(),
            Mlp::new(&[23, 256, 256, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap(),
        ];
        for net in &nets {
            for batch in [1, 31, 64, 100, 257, 2560] {
                let x = DMatrix::from_fn(net.input_dim(), batch, |_, _| rng.gen_range(-1.0f32..1.0));
                let c = DMatrix::from_fn(net.output_dim(), batch, |_, _| rng.gen_range(-1.0f32..1.0));
                for mode in [GradMode::Overwrite, GradMode::Accumulate, GradMode::Skip] {
                    let one = pass(net, &x, &c, 1, mode);
                    for threads in [2, 3] {
                        let many = pass(net, &x, &c, threads, mode);
                        let what = format!("batch {batch}, {mode:?}, {threads} threads");
                        assert!(same_bits(one.0.as_slice(), many.0.as_slice()), "outputs, {what}");
                        assert!(same_bits(one.1.as_slice(), many.1.as_slice()), "input grads, {what}");
                        assert!(same_bits(&one.2, &many.2), "parameter grads, {what}");
                    }
                }
            }
        }
    }

    #[test]
    fn skipping_parameter_gradients_gives_the_same_input_gradient_and_leaves_grads_alone() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let net =
            Mlp::new(&[7, 40, 33, 2], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
        for batch in [1, 64, 257] {
            let x = DMatrix::from_fn(7, batch, |_, _| rng.gen_range(-1.0f32..1.0));
            let c = DMatrix::from_fn(2, batch, |_, _| rng.gen_range(-1.0f32..1.0));
            let full = pass(&net, &x, &c, 1, GradMode::Overwrite);
            for threads in [1, 2, 3] {
                let skipped = pass(&net, &x, &c, threads, GradMode::Skip);
                assert!((&full.0 - &skipped.0).abs().max() < 1e-6, "outputs, batch {batch}");
                assert!((&full.1 - &skipped.1).abs().max() < 1e-6, "input grads, batch {batch}, {threads} threads");
                assert!(skipped.2.iter().all(|&g| g == 0.5), "grads were written, batch {batch}, {threads} threads");
            }
        }
    }

    #[test]
    fn invalid_sizes_are_errors() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(Mlp::new(&[3], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).is_err());
        assert!(Mlp::new(&[3, 0, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).is_err());
    }
}
