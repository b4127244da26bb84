//! Measures f32 GEMM throughput of the `gemm` crate (through bicql's wrapper), `matrixmultiply` and nalgebra's own
//! product on the shapes the networks use, to justify the choice documented in `src/nn/gemm.rs`.
//!
//! `cargo run -p bicql-core --release --example gemm_compare` (matrixmultiply's thread count is read from the
//! environment variable MATMUL_NUM_THREADS, so the example re-runs itself for 1 and 2 threads).
use bicql_core::nn::gemm::{flops, gemm, Op};
use nalgebra::DMatrix;
use std::time::Instant;

fn best_secs(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn main() {
    let shapes: [(usize, usize, usize, &str); 6] = [
        (2048, 2048, 2048, "2048^3"),
        (256, 256, 256, "W*X hidden, batch 256"),
        (256, 256, 23, "W*X first layer (in 23), batch 256"),
        (256, 23, 256, "dW first layer = dY*X^T (k = batch)"),
        (256, 2560, 256, "W*X hidden, batch 2560"),
        (1, 256, 256, "W*X output layer, batch 256"),
    ];
    let mm_threads = std::env::var("MATMUL_NUM_THREADS").ok();
    for &(m, n, k, name) in &shapes {
        let a = DMatrix::<f32>::from_fn(m, k, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1);
        let b = DMatrix::<f32>::from_fn(k, n, |i, j| ((i * 5 + j * 2) % 13) as f32 * 0.1);
        let mut c = DMatrix::<f32>::zeros(m, n);
        let f = flops(m, n, k);
        let reps = if m * n * k > 1 << 30 { 5 } else { 200 };
        let gf = |s: f64| f / s / 1e9;
        if mm_threads.is_none() {
            // The three operand forms of a dense layer in features x batch layout: forward W*X (NN), input
            // gradient W^T*dY (TN), weight gradient dY*X^T (NT). The transposed operands are stored transposed.
            let at = a.transpose();
            let bt = b.transpose();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let nn = pool.install(|| best_secs(reps, || gemm(1.0, &a, Op::Id, &b, Op::Id, 0.0, &mut c)));
                let tn = pool.install(|| best_secs(reps, || gemm(1.0, &at, Op::Tr, &b, Op::Id, 0.0, &mut c)));
                let nt = pool.install(|| best_secs(reps, || gemm(1.0, &a, Op::Id, &bt, Op::Tr, 0.0, &mut c)));
                println!(
                    "{name:40} gemm-crate {threads}t  NN {:6.1}  TN {:6.1}  NT {:6.1} GFLOP/s ({:.1} us NN)",
                    gf(nn),
                    gf(tn),
                    gf(nt),
                    nn * 1e6
                );
            }
            let nreps = if m * n * k > 1 << 30 { 1 } else { reps };
            let s = best_secs(nreps, || c.gemm(1.0, &a, &b, 0.0));
            println!("{name:40} nalgebra gemm   {:8.1} GFLOP/s", gf(s));
            let s = best_secs(nreps, || at.tr_mul_to(&b, &mut c));
            println!("{name:40} nalgebra tr_mul {:8.1} GFLOP/s", gf(s));
        } else {
            let s = best_secs(reps, || unsafe {
                // SAFETY: column-major contiguous matrices of the stated shapes.
                matrixmultiply::sgemm(
                    m,
                    k,
                    n,
                    1.0,
                    a.as_ptr(),
                    1,
                    m as isize,
                    b.as_ptr(),
                    1,
                    k as isize,
                    0.0,
                    c.as_mut_ptr(),
                    1,
                    m as isize,
                )
            });
            println!(
                "{name:40} matrixmultiply {}t {:8.1} GFLOP/s ({:.1} us)",
                mm_threads.as_deref().unwrap(),
                gf(s),
                s * 1e6
            );
        }
    }
    if mm_threads.is_none() {
        let exe = std::env::current_exe().unwrap();
        for t in ["1", "2"] {
            std::process::Command::new(&exe).env("MATMUL_NUM_THREADS", t).status().unwrap();
        }
    }
}
