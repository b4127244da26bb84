//! The project's one GEMM wrapper: `C = alpha * op(A) * op(B) + beta * C` in f32 over nalgebra matrices.
//!
//! Every matrix product of the networks goes through [`gemm()`]. It is a safe shell around the `gemm` crate's
//! kernels (the only `unsafe` of the nn module is here): shapes are checked against each other, strides are read
//! from the nalgebra storage, and `op(X) = Xᵀ` is expressed by swapping the row and column strides, so a transpose
//! never copies.
//!
//! # Why the `gemm` crate
//!
//! Measured on the project machine (2 vCPUs of an AVX-512 Xeon, f32, column-major operands, GFLOP/s of the best
//! of several runs, `cargo run -p bicql-core --release --example gemm_compare`; the machine is shared and noisy,
//! repeated runs moved 2-thread figures by up to ±25 %):
//!
//! | shape `m × n × k` (what it is)            | `gemm` 1t | `gemm` 2t | matrixmultiply 1t | matrixmultiply 2t | nalgebra `gemm`* | nalgebra `tr_mul` |
//! |---|---|---|---|---|---|---|
//! | 2048³ (peak)                               | 155 | 287–308 | 118 | 152–209 | 167–200 | 8–10 |
//! | 256×256×256 (hidden layer, batch 256)      | 172 | 264–328 | 148 | 155–223 | 197–208 | 13 |
//! | 256×256×23 (first layer, HalfCheetah)      | 153 | 146     | 135 | 127     | 134     | 7.5 |
//! | 256×2560×256 (hidden layer, 2560 rows)     | 176 | 342     | 142 | 198–201 | 199–204 | 10–11 |
//! | 1×256×256 (output layer)                   | 63  | 60      | 5   | 5       | 0.9     | 13 |
//!
//! \* nalgebra's `gemm` hands large products to matrixmultiply, here with its threading feature on (2 threads).
//!
//! The `gemm` crate is fastest everywhere, scales to both cores on large products, and handles the thin output
//! layer without a 10x cliff. The transposed forms the backward pass uses are as fast as `A B` at 2048³ and
//! within 10 % at 256³ (`Aᵀ B` 158 and `A Bᵀ` 158 GFLOP/s on 1 thread), except `Aᵀ B` with a 23-wide result
//! (53 GFLOP/s), which the layers never ask for. nalgebra's `tr_mul` (the obvious way to write `Wᵀ δ`) is 10–20x
//! slower, which is why every product goes through this wrapper.
//!
//! # CPU dispatch and threads
//!
//! The `gemm` crate picks its micro-kernel (AVX-512, AVX2+FMA or scalar) at run time from the CPU it finds, so a
//! binary built here runs on any x86-64 CI machine; nothing is compiled with `target-cpu=native`.
//!
//! Threads come from the ambient rayon pool (the program's global pool, or whichever pool the caller `install`ed):
//! this module never builds a pool. [`Parallelism::Auto`] runs a product on the pool only when its size makes that
//! pay (see [`PARALLEL_MIN_FLOP`]); [`Parallelism::Serial`] is for callers that already split the work across the
//! pool themselves.

use ::gemm as gemm_crate;
use nalgebra::{Dim, Matrix, RawStorage, RawStorageMut};

/// Whether an operand enters the product as it is or transposed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// `op(X) = X`.
    Id,
    /// `op(X) = Xᵀ`, read through swapped strides (no copy).
    Tr,
}

/// How a product may use the ambient rayon pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Parallelism {
    /// On the current rayon pool when the product has at least [`PARALLEL_MIN_FLOP`] flops, serial otherwise.
    Auto,
    /// Always on the calling thread.
    Serial,
}

/// Products smaller than this (in flops, `2 m n k`) run serially under [`Parallelism::Auto`]: the first layer's
/// 256×256×23 product (3 Mflop) was measured slower on 2 threads (146 GFLOP/s) than on 1 (153), while 256³
/// (34 Mflop) gains 1.5–1.9x. The `gemm` crate applies its own, similar threshold on top.
pub const PARALLEL_MIN_FLOP: usize = 2 * 128 * 128 * 128;

/// `C = alpha * op(A) * op(B) + beta * C`, on the ambient rayon pool when large enough.
///
/// Like BLAS, `beta == 0` means `C` is not read (so it may hold anything, NaN included).
///
/// # Panics
/// When the shapes do not agree: `op(A)` is `m × k`, `op(B)` is `k × n` and `C` is `m × n`. A mismatch is a
/// programmer error of the nn code, not a user input error.
///
/// # Example
/// ```
/// use bicql_core::nn::gemm::{gemm, Op};
/// use nalgebra::DMatrix;
/// let a = DMatrix::from_row_slice(2, 3, &[1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0]);
/// let b = DMatrix::from_row_slice(2, 1, &[1.0f32, 1.0]);
/// let mut c = DMatrix::zeros(3, 1);
/// gemm(1.0, &a, Op::Tr, &b, Op::Id, 0.0, &mut c); // c = aᵀ b
/// assert_eq!(c.as_slice(), &[5.0, 7.0, 9.0]);
/// ```
pub fn gemm<R1, C1, SA, R2, C2, SB, R3, C3, SC>(
    alpha: f32,
    a: &Matrix<f32, R1, C1, SA>,
    op_a: Op,
    b: &Matrix<f32, R2, C2, SB>,
    op_b: Op,
    beta: f32,
    c: &mut Matrix<f32, R3, C3, SC>,
) where
    R1: Dim,
    C1: Dim,
    SA: RawStorage<f32, R1, C1>,
    R2: Dim,
    C2: Dim,
    SB: RawStorage<f32, R2, C2>,
    R3: Dim,
    C3: Dim,
    SC: RawStorageMut<f32, R3, C3>,
{
    gemm_with(alpha, a, op_a, b, op_b, beta, c, Parallelism::Auto)
}

/// [`gemm()`] with an explicit [`Parallelism`].
#[allow(clippy::too_many_arguments)]
pub fn gemm_with<R1, C1, SA, R2, C2, SB, R3, C3, SC>(
    alpha: f32,
    a: &Matrix<f32, R1, C1, SA>,
    op_a: Op,
    b: &Matrix<f32, R2, C2, SB>,
    op_b: Op,
    beta: f32,
    c: &mut Matrix<f32, R3, C3, SC>,
    parallelism: Parallelism,
) where
    R1: Dim,
    C1: Dim,
    SA: RawStorage<f32, R1, C1>,
    R2: Dim,
    C2: Dim,
    SB: RawStorage<f32, R2, C2>,
    R3: Dim,
    C3: Dim,
    SC: RawStorageMut<f32, R3, C3>,
{
    let a = Operand::new(a.shape(), a.strides(), op_a, a.as_ptr());
    let b = Operand::new(b.shape(), b.strides(), op_b, b.as_ptr());
    let (m, n) = c.shape();
    assert_eq!(a.rows, m, "gemm: op(A) has {} rows but C has {m}", a.rows);
    assert_eq!(b.cols, n, "gemm: op(B) has {} columns but C has {n}", b.cols);
    assert_eq!(a.cols, b.rows, "gemm: op(A) is {}x{} but op(B) is {}x{}", a.rows, a.cols, b.rows, b.cols);
    let k = a.cols;
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 || alpha == 0.0 {
        // Nothing to multiply: C = beta * C (BLAS semantics: beta == 0 overwrites, even NaN).
        if beta == 0.0 {
            c.fill(0.0);
        } else if beta != 1.0 {
            c.iter_mut().for_each(|x| *x *= beta);
        }
        return;
    }
    let (c_rs, c_cs) = c.strides();
    let flop = 2usize.saturating_mul(m).saturating_mul(n).saturating_mul(k);
    let par = match parallelism {
        Parallelism::Auto if flop >= PARALLEL_MIN_FLOP && super::threads::available() > 1 => {
            gemm_crate::Parallelism::Rayon(0)
        }
        _ => gemm_crate::Parallelism::None,
    };
    let c_ptr = c.as_mut_ptr();
    let _flush = FlushDenormals::new();
    // SAFETY: the pointers and strides come from live nalgebra matrices whose shapes were checked above to give an
    // `m x k` op(A), a `k x n` op(B) and an `m x n` C, so every element the kernel reads or writes lies inside its
    // matrix's storage. `c` is borrowed mutably, so it cannot alias `a` or `b` (borrowed shared), and nalgebra
    // storage never maps two elements of one matrix to the same address, so the kernel's writes to C do not race
    // even when it splits C across rayon threads. With `read_dst == false` (beta == 0) C is written, never read.
    // The gemm crate computes `dst = alpha_g * dst + beta_g * lhs * rhs`, hence the swapped scalars.
    unsafe {
        gemm_crate::gemm(
            m,
            n,
            k,
            c_ptr,
            c_cs as isize,
            c_rs as isize,
            beta != 0.0,
            a.ptr,
            a.cs,
            a.rs,
            b.ptr,
            b.cs,
            b.rs,
            beta,
            alpha,
            false,
            false,
            false,
            par,
        );
    }
}

/// The shape and strides of `op(X)`: a transpose is the same memory with row and column strides swapped.
struct Operand {
    rows: usize,
    cols: usize,
    rs: isize,
    cs: isize,
    ptr: *const f32,
}

impl Operand {
    fn new(shape: (usize, usize), strides: (usize, usize), op: Op, ptr: *const f32) -> Self {
        let (rows, cols) = shape;
        let (rs, cs) = (strides.0 as isize, strides.1 as isize);
        match op {
            Op::Id => Operand { rows, cols, rs, cs, ptr },
            Op::Tr => Operand { rows: cols, cols: rows, rs: cs, cs: rs, ptr },
        }
    }
}

/// The flops of one `m × k` by `k × n` product (`2 m n k`), the unit every GFLOP/s figure of nn is counted in.
pub fn flops(m: usize, n: usize, k: usize) -> f64 {
    2.0 * m as f64 * n as f64 * k as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> DMatrix<f32> {
        DMatrix::from_fn(rows, cols, |_, _| rng.gen_range(-1.0f32..1.0))
    }

    fn naive(
        alpha: f32,
        a: &DMatrix<f32>,
        op_a: Op,
        b: &DMatrix<f32>,
        op_b: Op,
        beta: f32,
        c: &DMatrix<f32>,
    ) -> DMatrix<f32> {
        let at = |i: usize, p: usize| if op_a == Op::Id { a[(i, p)] } else { a[(p, i)] } as f64;
        let bt = |p: usize, j: usize| if op_b == Op::Id { b[(p, j)] } else { b[(j, p)] } as f64;
        let k = if op_a == Op::Id { a.ncols() } else { a.nrows() };
        DMatrix::from_fn(c.nrows(), c.ncols(), |i, j| {
            let dot: f64 = (0..k).map(|p| at(i, p) * bt(p, j)).sum();
            let old = if beta == 0.0 { 0.0 } else { beta as f64 * c[(i, j)] as f64 };
            (alpha as f64 * dot + old) as f32
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn check(m: usize, n: usize, k: usize, op_a: Op, op_b: Op, alpha: f32, beta: f32, par: Parallelism) {
        let mut rng = ChaCha8Rng::seed_from_u64((m * 1_000_003 + n * 1009 + k) as u64);
        let a = if op_a == Op::Id { random(m, k, &mut rng) } else { random(k, m, &mut rng) };
        let b = if op_b == Op::Id { random(k, n, &mut rng) } else { random(n, k, &mut rng) };
        let c0 = random(m, n, &mut rng);
        let want = naive(alpha, &a, op_a, &b, op_b, beta, &c0);
        let mut c = c0.clone();
        if beta == 0.0 {
            c.fill(f32::NAN); // beta == 0 must not read C
        }
        gemm_with(alpha, &a, op_a, &b, op_b, beta, &mut c, par);
        let tol = 1e-5 * (k as f32).max(1.0).sqrt() * 4.0;
        for (x, y) in c.iter().zip(want.iter()) {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{m}x{n}x{k} {op_a:?}{op_b:?}: {x} vs {y}");
        }
    }

    #[test]
    fn matches_naive_for_all_transposes_and_odd_sizes() {
        let sizes = [
            (1, 1, 1),
            (7, 13, 5),
            (13, 7, 1),
            (257, 3, 9),
            (3, 257, 31),
            (1, 64, 300),
            (64, 1, 300),
            (65, 67, 129),
            (256, 23, 256),
            (300, 256, 257),
        ];
        for &(m, n, k) in &sizes {
            for op_a in [Op::Id, Op::Tr] {
                for op_b in [Op::Id, Op::Tr] {
                    for (alpha, beta) in [(1.0, 0.0), (0.5, 1.0), (-2.0, 0.25)] {
                        for par in [Parallelism::Auto, Parallelism::Serial] {
                            check(m, n, k, op_a, op_b, alpha, beta, par);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn empty_inner_dimension_scales_c() {
        let a = DMatrix::<f32>::zeros(3, 0);
        let b = DMatrix::<f32>::zeros(0, 2);
        let mut c = DMatrix::from_element(3, 2, 2.0f32);
        gemm(1.0, &a, Op::Id, &b, Op::Id, 0.5, &mut c);
        assert!(c.iter().all(|&x| x == 1.0));
        gemm(1.0, &a, Op::Id, &b, Op::Id, 0.0, &mut c);
        assert!(c.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn works_on_views_with_strides() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let big_a = random(20, 30, &mut rng);
        let big_b = random(30, 20, &mut rng);
        let a = big_a.view((2, 3), (5, 7));
        let b = big_b.view((1, 4), (7, 6));
        let mut big_c = DMatrix::<f32>::zeros(9, 9);
        gemm(1.0, &a, Op::Id, &b, Op::Id, 0.0, &mut big_c.view_mut((1, 2), (5, 6)));
        let want = a.clone_owned() * b.clone_owned();
        assert!((big_c.view((1, 2), (5, 6)) - want).abs().max() < 1e-5);
        assert_eq!(big_c[(0, 0)], 0.0);
    }

    #[test]
    #[should_panic(expected = "gemm")]
    fn shape_mismatch_panics() {
        let a = DMatrix::<f32>::zeros(3, 4);
        let b = DMatrix::<f32>::zeros(5, 2);
        let mut c = DMatrix::<f32>::zeros(3, 2);
        gemm(1.0, &a, Op::Id, &b, Op::Id, 0.0, &mut c);
    }
}

/// While alive, the calling thread's SSE control register flushes denormal results to zero and
/// treats denormal inputs as zero (MXCSR FTZ | DAZ); the previous mode comes back on drop.
///
/// Why: Adam's moment estimates of parameters whose gradient is zero (dead ReLU units) decay
/// geometrically through the denormal range, where every operation takes a microcode assist;
/// measured on a Hopper SAC run, updates fell from 185/s to 120/s by 20k env steps and the
/// element-wise loops went from 3 % to 27 % of the time. The nn code enters this mode only
/// around its own loops and products, so MuJoCo (which runs on the same threads) never sees
/// it, and the bit-exact conformance of the tasks is untouched. The values flushed are below
/// 1.2e-38, far under anything that moves a network's output.
pub(crate) struct FlushDenormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = 0x8040;

impl FlushDenormals {
    #[inline(always)]
    pub(crate) fn new() -> FlushDenormals {
        #[cfg(target_arch = "x86_64")]
        {
            let mut saved: u32 = 0;
            // SAFETY: stmxcsr/ldmxcsr read and write this thread's SSE control register, which
            // every x86-64 CPU has; setting FTZ and DAZ changes only how denormals are rounded.
            unsafe {
                std::arch::asm!("stmxcsr [{}]", in(reg) &mut saved, options(nostack, preserves_flags));
                let flushed = saved | FTZ_DAZ;
                if flushed != saved {
                    std::arch::asm!("ldmxcsr [{}]", in(reg) &flushed, options(nostack, preserves_flags));
                }
            }
            FlushDenormals { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        FlushDenormals {}
    }
}

impl Drop for FlushDenormals {
    #[inline(always)]
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if self.saved & FTZ_DAZ != FTZ_DAZ {
            // SAFETY: restores the value read from this thread's register in `new`.
            unsafe { std::arch::asm!("ldmxcsr [{}]", in(reg) &self.saved, options(nostack, preserves_flags)) };
        }
    }
}

#[cfg(test)]
mod denormal_tests {
    use super::FlushDenormals;

    #[test]
    fn denormals_flush_inside_the_guard_only() {
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        let half = std::hint::black_box(0.5f32);
        assert!(tiny * half > 0.0, "outside: gradual underflow");
        {
            let _guard = FlushDenormals::new();
            assert_eq!(std::hint::black_box(tiny) * std::hint::black_box(half), 0.0, "inside: flushed to zero");
        }
        assert!(std::hint::black_box(tiny) * std::hint::black_box(half) > 0.0, "restored");
    }
}
