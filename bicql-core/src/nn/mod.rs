//! The neural-network core of bicql: f32 MLPs with hand-written backward passes, Adam, and SAC's policy head.
//!
//! Data layout: a batch is a column-major `features x batch` nalgebra matrix, one sample per contiguous column
//! (see `dense.rs` for why). Every matrix product goes through [`gemm`], the module's one `unsafe` wrapper around
//! the `gemm` crate's runtime-dispatched (AVX-512 / AVX2 / scalar) kernels. Nothing allocates in a training loop's
//! steady state: forward/backward buffers live in an [`MlpTape`], gradients in [`MlpGrads`], both reused.
//!
//! A training step of a Q network, as SAC or BiCQL-ML does it:
//! ```
//! use bicql_core::nn::{Activation, Adam, AdamConfig, GradMode, Init, InputGrad, Mlp, MlpTape};
//! use nalgebra::DMatrix;
//! use rand::SeedableRng;
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
//! let mut q = Mlp::new(&[23, 256, 256, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng)?;
//! let (mut tape, mut grads, mut adam) = (MlpTape::default(), q.zero_grads(), Adam::new(AdamConfig::default()));
//! let (x, target) = (DMatrix::<f32>::zeros(23, 256), DMatrix::<f32>::zeros(1, 256));
//! let values = q.forward(&x, &mut tape);
//! let d_values = (values - &target) / 256.0; // d/dQ of mean (Q - y)² / 2
//! q.backward(&mut tape, &d_values, &mut grads, GradMode::Overwrite, InputGrad::Skip);
//! adam.step_mlp(&mut q, &grads)?;
//! # Ok::<(), bicql_core::nn::NnError>(())
//! ```
//!
//! Threads: products use the ambient rayon pool (see [`gemm`]); the caller sets its size.

pub mod activation;
pub mod adam;
pub mod bench;
pub mod dense;
pub mod error;
pub mod gemm;
pub mod init;
pub mod mlp;
pub mod params;
pub mod policy;
mod simd;
pub mod threads;

#[cfg(test)]
mod gradcheck;

pub use activation::Activation;

/// The widest layer a configuration may ask for: a 16,384² layer is 1 GiB of f32 weights (its Adam
/// moments twice that) on a machine of 24 GiB; wider is a typo, refused before anything is allocated.
pub const MAX_WIDTH: usize = 16_384;

/// The most rows one batch may have (2^20; BiCQL-ML's critic step counts `batch_size × num_samples`).
pub const MAX_BATCH: usize = 1 << 20;

/// What is wrong with a configuration's hidden widths (`None`: each is 1 to [`MAX_WIDTH`], and there is
/// at least one), said as the field's value and the rule.
///
/// ```
/// assert!(bicql_core::nn::hidden_problem(&[256, 256]).is_none());
/// assert!(bicql_core::nn::hidden_problem(&[]).is_some());
/// assert!(bicql_core::nn::hidden_problem(&[256, 1 << 40]).unwrap().contains("1 to 16384"));
/// ```
pub fn hidden_problem(hidden: &[usize]) -> Option<String> {
    (hidden.is_empty() || hidden.iter().any(|&w| w == 0 || w > MAX_WIDTH))
        .then(|| format!("is {hidden:?}; it needs at least one layer, each 1 to {MAX_WIDTH} wide"))
}

/// What is wrong with a batch size (`None`: 1 to [`MAX_BATCH`] rows).
pub fn batch_problem(rows: usize) -> Option<String> {
    (rows == 0 || rows > MAX_BATCH).then(|| format!("is {rows}; it must be 1 to {MAX_BATCH} rows"))
}
pub use adam::{soft_update, Adam, AdamConfig};
pub use dense::{Dense, DenseGrads, GradMode};
pub use error::NnError;
pub use init::Init;
pub use mlp::{InputGrad, Mlp, MlpGrads, MlpTape};
pub use params::{strip_prefix, with_prefix, NamedTensor};
pub use policy::{PolicySample, SquashedGaussian};
pub use threads::serial;
