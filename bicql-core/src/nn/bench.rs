//! `bicql bench nn`: how close the networks' training steps come to the machine's f32 GEMM peak.
//!
//! One run measures, for 1 thread and for all available threads (each on its own local rayon pool, installed for
//! the measurement only):
//! - the GEMM peak: a 2048³ product through [`super::gemm`], best of several;
//! - a SAC/BiCQL critic training step on HalfCheetah dims (`[17 + 6, 256, 256, 1]`, batch 256): forward, backward,
//!   Adam, with the time of each part and of the same GEMMs alone, so it shows where time goes;
//! - the same network on 2560 rows (256 states x 10 sampled actions, BiCQL-ML's soft-value estimate), forward and
//!   backward.
//!
//! GFLOP/s count GEMM flops only (`2 m n k` per product), the fraction is of the measured peak with the same
//! number of threads. The machine is shared and noisy (the other core especially), so each step is timed many
//! times and both the best and the median are reported; the peak is a best-of, like the best step time, and
//! the parts (forward, backward, Adam, GEMMs alone) are best-ofs too.

use super::dense::GradMode;
use super::gemm::{flops, gemm, Op};
use super::mlp::{InputGrad, Mlp, MlpTape};
use super::{Activation, Adam, AdamConfig, Init};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::time::Instant;

/// What to measure; `Default` is the full benchmark (about 10 s on 2 cores).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct NnBenchConfig {
    /// Thread counts to measure, each on a fresh local rayon pool. Default: 1 and all available (if more).
    pub threads: Vec<usize>,
    /// Side of the largest square GEMM of the peak measurement; the peak is the best rate over
    /// the sides 256, 512, ... up to this one (on one core the largest side can fall out of cache
    /// and run slower than the middle ones, so no single size is the peak).
    pub peak_size: usize,
    /// Repetitions of each timed training step.
    pub step_repetitions: usize,
}

impl Default for NnBenchConfig {
    fn default() -> Self {
        let all = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let threads = if all > 1 { vec![1, all] } else { vec![1] };
        NnBenchConfig { threads, peak_size: 2048, step_repetitions: 300 }
    }
}

/// The whole benchmark's result, serialisable for `--json`; `Display` prints a table.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct NnBenchReport {
    /// The SIMD level the GEMM kernels dispatch to on this CPU.
    pub simd: String,
    /// One entry per thread count.
    pub runs: Vec<ThreadRun>,
}

/// Everything measured with one thread count.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ThreadRun {
    /// Threads of the rayon pool.
    pub threads: usize,
    /// Best GFLOP/s of the square peak GEMM.
    pub gemm_peak_gflops: f64,
    /// Critic training step, batch 256: forward + backward + Adam.
    pub train_step_256: StepTiming,
    /// Forward + backward on 2560 rows (no optimiser step).
    pub forward_backward_2560: StepTiming,
}

/// Timing of one kind of step.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepTiming {
    /// Layer widths of the network.
    pub sizes: Vec<usize>,
    /// Rows (samples) per step.
    pub batch: usize,
    /// GEMM flops of one step.
    pub gflop: f64,
    /// Best wall time of the whole step, microseconds.
    pub best_us: f64,
    /// Median wall time of the whole step, microseconds.
    pub median_us: f64,
    /// GEMM GFLOP/s of the whole step at its best time (`gflop / best`).
    pub gflops: f64,
    /// `gflops / gemm_peak_gflops` (best step against best peak).
    pub fraction_of_peak: f64,
    /// The same at the median step time.
    pub fraction_of_peak_median: f64,
    /// Best time of the forward pass alone.
    pub forward_us: f64,
    /// Best time of the backward pass alone.
    pub backward_us: f64,
    /// Best time of the Adam step alone (0 when the step has none).
    pub adam_us: f64,
    /// Best time of the step's GEMMs alone (same shapes, no bias, activation or copies), run on the full batch
    /// with [`super::gemm::Parallelism::Auto`], as the MLP runs them (the rest of the step is bias, activations and
    /// copies).
    pub gemm_only_us: f64,
}

/// Runs the benchmark. Takes seconds; meant for `bicql bench nn`, not for tests.
pub fn run(config: &NnBenchConfig) -> NnBenchReport {
    let runs = config
        .threads
        .iter()
        .map(|&threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("building a rayon pool");
            pool.install(|| {
                let peak = measure_gemm_peak(config.peak_size);
                let sizes = [17 + 6, 256, 256, 1];
                let train_step_256 = time_step(&sizes, 256, true, peak, config.step_repetitions);
                let forward_backward_2560 = time_step(&sizes, 2560, false, peak, config.step_repetitions / 5 + 1);
                ThreadRun { threads, gemm_peak_gflops: peak, train_step_256, forward_backward_2560 }
            })
        })
        .collect();
    NnBenchReport { simd: simd_level().to_string(), runs }
}

/// The f32 GEMM peak of the current pool in GFLOP/s: the best rate of square products of sides
/// 256, 512, ... up to `max_side` (on one core the largest can fall out of cache and run slower
/// than the middle ones, so no single size is the peak).
pub fn measure_gemm_peak(max_side: usize) -> f64 {
    let sides = std::iter::successors(Some(max_side.min(256)), |&n| Some(n * 2)).take_while(|&n| n <= max_side);
    sides.map(gemm_peak).fold(0.0, f64::max)
}

/// The best kernel family the CPU offers to the `gemm` crate's runtime dispatch.
pub fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if std::arch::is_x86_feature_detected!("fma") && std::arch::is_x86_feature_detected!("avx2") {
            return "avx2+fma";
        }
    }
    "scalar/other"
}

fn gemm_peak(n: usize) -> f64 {
    let a = DMatrix::<f32>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.01);
    let b = DMatrix::<f32>::from_fn(n, n, |i, j| ((i * 5 + j * 2) % 13) as f32 * 0.01);
    let mut c = DMatrix::<f32>::zeros(n, n);
    let reps = if n >= 1024 { 10 } else { 50 };
    let best = (0..=reps)
        .map(|_| {
            let t = Instant::now();
            gemm(1.0, &a, Op::Id, &b, Op::Id, 0.0, &mut c);
            t.elapsed().as_secs_f64()
        })
        .skip(1) // warm-up
        .fold(f64::INFINITY, f64::min);
    flops(n, n, n) / best / 1e9
}

/// `(best, median)` wall time of `f` in microseconds over `reps` runs, after a warm-up.
fn time_us(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    for _ in 0..reps.min(20) {
        f();
    }
    let mut times: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    times.sort_by(f64::total_cmp);
    (times[0], times[times.len() / 2])
}

fn best_us(reps: usize, f: impl FnMut()) -> f64 {
    time_us(reps, f).0
}

fn time_step(sizes: &[usize], batch: usize, with_adam: bool, peak: f64, reps: usize) -> StepTiming {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut net = Mlp::new(sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng)
        .expect("benchmark network sizes are valid");
    let x = DMatrix::<f32>::from_fn(net.input_dim(), batch, |_, _| rng.gen_range(-1.0..1.0));
    let d_out = DMatrix::<f32>::from_fn(net.output_dim(), batch, |_, _| rng.gen_range(-1.0..1.0) / batch as f32);
    let mut tape = MlpTape::default();
    let mut grads = net.zero_grads();
    // A tiny learning rate keeps the network (and so the ReLU pattern) statistically the same over the run.
    let mut adam = Adam::new(AdamConfig { lr: 1e-7, ..AdamConfig::default() });
    net.forward(&x, &mut tape);
    net.backward(&mut tape, &d_out, &mut grads, GradMode::Overwrite, InputGrad::Skip);

    let forward_us = best_us(reps, || {
        net.forward(&x, &mut tape);
    });
    let backward_us =
        best_us(reps, || net.backward(&mut tape, &d_out, &mut grads, GradMode::Overwrite, InputGrad::Skip));
    let adam_us =
        if with_adam { best_us(reps, || adam.step_mlp(&mut net, &grads).expect("same network")) } else { 0.0 };
    let (best, median) = time_us(reps, || {
        net.forward(&x, &mut tape);
        net.backward(&mut tape, &d_out, &mut grads, GradMode::Overwrite, InputGrad::Skip);
        if with_adam {
            adam.step_mlp(&mut net, &grads).expect("same network");
        }
    });
    let gemm_only_us = gemm_only(&net, batch, reps);
    let gflop = (net.forward_flops(batch) + net.backward_flops(batch, InputGrad::Skip)) / 1e9;
    let gflops = gflop / (best * 1e-6);
    StepTiming {
        sizes: sizes.to_vec(),
        batch,
        gflop,
        best_us: best,
        median_us: median,
        gflops,
        fraction_of_peak: gflops / peak,
        fraction_of_peak_median: gflop / (median * 1e-6) / peak,
        forward_us,
        backward_us,
        adam_us,
        gemm_only_us,
    }
}

/// The GEMMs of one forward + backward pass with the same shapes and operand forms, nothing else.
fn gemm_only(net: &Mlp, batch: usize, reps: usize) -> f64 {
    let acts: Vec<DMatrix<f32>> = net.sizes().iter().map(|&n| DMatrix::from_element(n, batch, 0.5)).collect();
    let mut outs = acts.clone();
    let mut dws: Vec<DMatrix<f32>> = net.layers.iter().map(|l| l.weight.clone()).collect();
    best_us(reps, || {
        for (i, l) in net.layers.iter().enumerate() {
            gemm(1.0, &l.weight, Op::Id, &acts[i], Op::Id, 0.0, &mut outs[i + 1]);
        }
        for (i, l) in net.layers.iter().enumerate().rev() {
            gemm(1.0, &acts[i + 1], Op::Id, &acts[i], Op::Tr, 0.0, &mut dws[i]);
            if i > 0 {
                gemm(1.0, &l.weight, Op::Tr, &acts[i + 1], Op::Id, 0.0, &mut outs[i]);
            }
        }
    })
}

impl fmt::Display for NnBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "nn benchmark (f32, GEMM kernels: {})", self.simd)?;
        for run in &self.runs {
            writeln!(f, "\n{} thread(s): GEMM peak {:.1} GFLOP/s", run.threads, run.gemm_peak_gflops)?;
            for (name, s) in [
                ("critic train step (fwd+bwd+Adam)", &run.train_step_256),
                ("critic forward+backward", &run.forward_backward_2560),
            ] {
                writeln!(
                    f,
                    "  {name}, {:?} x {}: best {:.0} us = {:.1} GFLOP/s = {:.0}% of peak (median {:.0} us = {:.0}%)",
                    s.sizes,
                    s.batch,
                    s.best_us,
                    s.gflops,
                    100.0 * s.fraction_of_peak,
                    s.median_us,
                    100.0 * s.fraction_of_peak_median
                )?;
                writeln!(
                    f,
                    "    best of each part: forward {:.0} us, backward {:.0} us, Adam {:.0} us; the GEMMs alone {:.0} us",
                    s.forward_us, s.backward_us, s.adam_us, s.gemm_only_us
                )?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_benchmark_runs_and_serialises() {
        let report = run(&NnBenchConfig { threads: vec![1], peak_size: 64, step_repetitions: 2 });
        assert_eq!(report.runs.len(), 1);
        let s = &report.runs[0].train_step_256;
        assert!(s.gflop > 0.0 && s.median_us > 0.0 && s.gflops.is_finite());
        let json = serde_json::to_string(&report).unwrap();
        let back: NnBenchReport = serde_json::from_str(&json).unwrap();
        assert_eq!(back.runs[0].threads, 1);
        assert!(report.to_string().contains("GEMM peak"));
    }
}
