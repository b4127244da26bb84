//! Times each GEMM of a critic step (HalfCheetah dims, batch 256) on its own: `cargo run --release --example gemm_shapes`.
use bicql_core::nn::gemm::{flops, gemm, Op};
use nalgebra::DMatrix;
use std::time::Instant;

fn median_us(reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..20 {
        f();
    }
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

fn main() {
    let b: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(256);
    // (name, m, n, k, op_a, op_b): C (m x n) = op(A) op(B)
    let cases = [
        ("fwd L0 W*X", 256, b, 23, Op::Id, Op::Id),
        ("fwd L1 W*X", 256, b, 256, Op::Id, Op::Id),
        ("fwd L2 W*X", 1, b, 256, Op::Id, Op::Id),
        ("bwd L2 dW=d*X^T", 1, 256, b, Op::Id, Op::Tr),
        ("bwd L2 dX=W^T*d", 256, b, 1, Op::Tr, Op::Id),
        ("bwd L1 dW=d*X^T", 256, 256, b, Op::Id, Op::Tr),
        ("bwd L1 dX=W^T*d", 256, b, 256, Op::Tr, Op::Id),
        ("bwd L0 dW=d*X^T", 256, 23, b, Op::Id, Op::Tr),
    ];
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        for &(name, m, n, k, oa, ob) in &cases {
            let a =
                if oa == Op::Id { DMatrix::<f32>::from_element(m, k, 0.5) } else { DMatrix::from_element(k, m, 0.5) };
            let bm =
                if ob == Op::Id { DMatrix::<f32>::from_element(k, n, 0.5) } else { DMatrix::from_element(n, k, 0.5) };
            let mut c = DMatrix::<f32>::zeros(m, n);
            let us = pool.install(|| median_us(300, || gemm(1.0, &a, oa, &bm, ob, 0.0, &mut c)));
            println!("{threads}t {name:18} {m:4}x{n:4}x{k:4}: {us:8.1} us {:7.1} GFLOP/s", flops(m, n, k) / us / 1e3);
        }
    }
}
