//! Runtime SIMD dispatch for the element-wise loops (activations, gradient sums, Adam, Polyak).
//!
//! The crate is compiled for baseline x86-64 (SSE2) so that it runs on any CI machine. [`vectorized`] runs a
//! closure inside a function compiled for the best instruction set the CPU has (AVX-512, else AVX2+FMA), through
//! `pulp`'s safe dispatch, so the compiler's auto-vectoriser can use wide registers. The closure's loops must be
//! inlined into it: helpers called from it are `#[inline(always)]`.
//!
//! Measured on the project machine (AVX-512, `cargo run --release --example adam_speed`): Adam over the 72 k
//! parameters of a 23-256-256-1 critic takes 51 us compiled for SSE2 and 43 us dispatched to AVX-512. It is
//! memory-bound (four streams per parameter), so the real gain comes from running it on both cores (24 us), see
//! `adam.rs`. The ReLU backward pass over a 256×256 block takes 10 us, its forward pass 5 us.

/// Runs `f` compiled for the CPU's best SIMD level, with denormals flushed to zero (see
/// `gemm::FlushDenormals` for why).
#[inline(always)]
pub(crate) fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    let _flush = super::gemm::FlushDenormals::new();
    pulp::Arch::new().dispatch(f)
}
