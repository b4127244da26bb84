//! Training-step speed of the learners against the machine's GEMM peak, measured in one run.
//!
//! For each task's dimensions, SAC updates on a random batch of 256 are timed (the median of
//! several windows, with the slowest and fastest: these machines' second core is shared and
//! noisy) on 1 thread and on all threads, and two independent 1-thread learners are run side
//! by side (the case of a sweep: two runs on two cores). GFLOP/s counts the update's GEMM
//! flops ([`SacLearner::update_flops`]); the peak is [`measure_gemm_peak`] on the same pool,
//! the higher of two measurements just before and just after the task's windows.
//! DAC's training step (a discriminator step, the batch relabelled, the SAC update) is measured
//! the same way ([`bench_dac`]).

use crate::dac::{DacConfig, Discriminator};
use crate::nn::bench::{measure_gemm_peak, simd_level};
use crate::replay_buffer::{Batch, ReplayBuffer};
use crate::reward::RewardSource;
use crate::sac::{SacConfig, SacLearner};
use bicql_envs::Task;
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// One task at one thread setting.
#[derive(Debug, Clone, Serialize)]
pub struct SacBench {
    /// Gymnasium's id of the task whose sizes are used, e.g. `Hopper-v4`.
    pub task: String,
    /// Observation size of the task.
    pub obs_dim: usize,
    /// Action size of the task.
    pub act_dim: usize,
    /// `"1 thread"`, `"2 threads"`, or `"2 × 1 thread side by side"`.
    pub setting: String,
    /// Cores in use: 1, or all of them (shared by one learner, or one learner each).
    pub threads: usize,
    /// Updates per second, the median window (summed over the runs side by side).
    pub updates_per_s: f64,
    /// The slowest and the fastest window's updates per second (summed likewise).
    pub updates_per_s_range: [f64; 2],
    /// GEMM GFLOP of one training step (the SAC update, plus the discriminator step for DAC).
    pub gflop_per_update: f64,
    /// Achieved GEMM GFLOP/s: `updates_per_s × gflop_per_update`.
    pub gflops: f64,
    /// GEMM peak of the threads used, measured in this run (the higher of the measurements just
    /// before and just after the task's windows).
    pub peak_gflops: f64,
    /// `gflops / peak_gflops`, at the median window.
    pub fraction_of_peak: f64,
    /// The fraction of the peak at the slowest and at the fastest window.
    pub fraction_of_peak_range: [f64; 2],
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct SacBenchReport {
    /// The best kernel family the CPU offers the `gemm` crate: `avx512f`, `avx2+fma` or
    /// `scalar/other`.
    pub simd: String,
    /// Transitions per update batch (SAC's default, 256).
    pub batch: usize,
    /// Hidden-layer widths of SAC's actor and critics (the defaults).
    pub hidden: Vec<usize>,
    /// One row per task and thread setting, in the order measured.
    pub results: Vec<SacBench>,
}

/// What one benchmarked training step updates: SAC alone, or SAC with DAC's discriminator.
#[derive(Clone)]
struct Subject {
    learner: SacLearner,
    discriminator: Option<Discriminator>,
    buffer: ReplayBuffer,
    batch: Batch,
}

impl Subject {
    fn new(task: Task, config: &SacConfig, seed: u64, dac: bool) -> Subject {
        let (o, a) = (task.observation_dim(), task.action_dim());
        // DAC as its default runs: with absorbing states, whose indicator the critics also take.
        let dac_config = DacConfig::default();
        let absorbing = dac && dac_config.absorbing_states;
        let config = &SacConfig { absorbing_states: absorbing, ..config.clone() };
        let learner = SacLearner::new(task.name(), o, a, config, seed).expect("benchmark sizes are valid");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let stored = o + usize::from(absorbing);
        let mut buffer = ReplayBuffer::new(stored, a, 4096);
        for _ in 0..4096 {
            let mut obs: Vec<f64> = (0..o).map(|_| rng.gen_range(-1.0..1.0)).collect();
            if absorbing {
                obs.push(0.0);
            }
            let action: Vec<f64> = (0..a).map(|_| rng.gen_range(-1.0..1.0)).collect();
            buffer.push(&obs, &action, rng.gen_range(-1.0..1.0), &obs, rng.gen_bool(0.01));
        }
        let mut batch = Batch::zeros(stored, a, config.batch_size);
        buffer.sample_into(&mut rng, &mut batch);
        let discriminator = dac.then(|| {
            let expert = DMatrix::from_fn(o + a, 4096, |_, _| rng.gen_range(-1.0f32..1.0));
            Discriminator::from_state_actions(expert, task, &dac_config).expect("benchmark sizes are valid")
        });
        Subject { learner, discriminator, buffer, batch }
    }

    fn flops(&self) -> f64 {
        let batch = self.batch.len();
        self.learner.update_flops(batch) + self.discriminator.as_ref().map_or(0.0, |d| d.step_flops(batch))
    }

    fn step(&mut self, rng: &mut ChaCha8Rng) {
        if let Some(d) = self.discriminator.as_mut() {
            d.learn(&self.buffer).expect("benchmark discriminator step");
            d.relabel(&mut self.batch);
        }
        self.learner.update(&self.batch, rng).expect("benchmark update");
    }
}

/// Rates measured in several timed windows: their median and their range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Windows {
    /// The median window's rate (the mean of the middle two for an even count).
    pub median: f64,
    /// The slowest window's rate.
    pub min: f64,
    /// The fastest window's rate.
    pub max: f64,
}

impl Windows {
    /// Summarises per-window rates.
    ///
    /// # Panics
    /// If `rates` is empty (the benchmarks always time at least one window).
    ///
    /// ```
    /// use bicql_core::bench::Windows;
    /// let w = Windows::of(&[3.0, 1.0, 10.0, 2.0]);
    /// assert_eq!((w.median, w.min, w.max), (2.5, 1.0, 10.0));
    /// ```
    pub fn of(rates: &[f64]) -> Windows {
        let mut sorted = rates.to_vec();
        sorted.sort_by(f64::total_cmp);
        let k = sorted.len();
        assert!(k > 0, "at least one window");
        let median = if k % 2 == 1 { sorted[k / 2] } else { 0.5 * (sorted[k / 2 - 1] + sorted[k / 2]) };
        Windows { median, min: sorted[0], max: sorted[k - 1] }
    }

    /// Every rate multiplied by `k` (GFLOP/s from steps/s, a fraction of the peak).
    fn scaled(self, k: f64) -> Windows {
        Windows { median: self.median * k, min: self.min * k, max: self.max * k }
    }

    /// The window-wise sum of independent runs' rates (runs side by side).
    fn sum(all: impl IntoIterator<Item = Windows>) -> Windows {
        all.into_iter().fold(Windows { median: 0.0, min: 0.0, max: 0.0 }, |a, b| Windows {
            median: a.median + b.median,
            min: a.min + b.min,
            max: a.max + b.max,
        })
    }
}

/// Times `windows` windows of `steps` calls of `step` (after a short warm-up).
fn time_windows(steps: usize, windows: usize, mut step: impl FnMut()) -> Windows {
    for _ in 0..steps.min(20) {
        step();
    }
    let rates: Vec<f64> = (0..windows.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..steps {
                step();
            }
            steps as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    Windows::of(&rates)
}

/// Training steps per second of one subject over `windows` windows of `updates` steps.
fn updates_per_s(subject: &mut Subject, updates: usize, windows: usize) -> Windows {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    time_windows(updates, windows, || subject.step(&mut rng))
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("building a benchmark pool")
}

/// Measures SAC updates for `tasks`, calling `progress` after each result.
pub fn bench_sac(tasks: &[Task], updates: usize, windows: usize, progress: impl FnMut(&SacBench)) -> SacBenchReport {
    bench_updates(tasks, updates, windows, false, progress)
}

/// Measures DAC's training step (discriminator step on 256 + 256 transitions with its gradient
/// penalty, the SAC batch relabelled, the SAC update) for `tasks`, as [`bench_sac`] does.
pub fn bench_dac(tasks: &[Task], updates: usize, windows: usize, progress: impl FnMut(&SacBench)) -> SacBenchReport {
    bench_updates(tasks, updates, windows, true, progress)
}

fn bench_updates(
    tasks: &[Task],
    updates: usize,
    windows: usize,
    dac: bool,
    mut progress: impl FnMut(&SacBench),
) -> SacBenchReport {
    let config = SacConfig::default();
    let all = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let one = pool(1);
    // The peak is measured just before and just after each task's windows and the higher one
    // kept: this machine's speed drifts by tens of percent over minutes, so a peak measured
    // once at the start is not the peak of later windows.
    let peaks = || {
        let peak_1 = one.install(|| measure_gemm_peak(1024));
        let peak_all = if all > 1 { pool(all).install(|| measure_gemm_peak(2048)) } else { peak_1 };
        (peak_1, peak_all)
    };
    let mut before = peaks();
    let mut results = Vec::new();
    for &task in tasks {
        let first_row = results.len();
        let subject = Subject::new(task, &config, 0, dac);
        let gflop = subject.flops() / 1e9;
        let row = |setting: String, threads: usize, ups: Windows, peak: f64| {
            let fraction = ups.scaled(gflop / peak);
            SacBench {
                task: task.gym_id().into(),
                obs_dim: task.observation_dim(),
                act_dim: task.action_dim(),
                setting,
                threads,
                updates_per_s: ups.median,
                updates_per_s_range: [ups.min, ups.max],
                gflop_per_update: gflop,
                gflops: ups.median * gflop,
                peak_gflops: peak,
                fraction_of_peak: fraction.median,
                fraction_of_peak_range: [fraction.min, fraction.max],
            }
        };
        let mut l = subject.clone();
        let single = one.install(|| updates_per_s(&mut l, updates, windows));
        let mut measured = vec![("1 thread".to_string(), 1, single)];
        if all > 1 {
            let mut l = subject.clone();
            let shared = pool(all).install(|| updates_per_s(&mut l, updates, windows));
            measured.push((format!("{all} threads"), all, shared));
            // Independent runs, one per core, each on its own 1-thread pool.
            let side_by_side = std::thread::scope(|s| {
                let handles: Vec<_> = (0..all)
                    .map(|i| {
                        let mut l = Subject::new(task, &config, i as u64, dac);
                        s.spawn(move || pool(1).install(|| updates_per_s(&mut l, updates, windows)))
                    })
                    .collect();
                Windows::sum(handles.into_iter().map(|h| h.join().expect("benchmark thread")))
            });
            measured.push((format!("{all} × 1 thread side by side"), all, side_by_side));
        }
        let after = peaks();
        let (peak_1, peak_all) = (before.0.max(after.0), before.1.max(after.1));
        for (setting, threads, ups) in measured {
            results.push(row(setting, threads, ups, if threads == 1 { peak_1 } else { peak_all }));
        }
        results[first_row..].iter().for_each(&mut progress);
        before = after;
    }
    SacBenchReport { simd: simd_level().into(), batch: config.batch_size, hidden: config.hidden, results }
}

/// BiCQL-ML steps for one task at one thread count.
#[derive(Debug, Clone, Serialize)]
pub struct IrlBench {
    /// Gymnasium's id of the task whose sizes are used, e.g. `Hopper-v4`.
    pub task: String,
    /// Threads of the rayon pool: 1 or all.
    pub threads: usize,
    /// Actions sampled per state for V̂, M (the default config's).
    pub num_samples: usize,
    /// Critic (Q) steps per second, the median window.
    pub q_steps_per_s: f64,
    /// The slowest and the fastest window's critic steps per second.
    pub q_steps_per_s_range: [f64; 2],
    /// Achieved GEMM GFLOP/s of the critic steps.
    pub q_step_gflops: f64,
    /// Critic GFLOP/s divided by `peak_gflops`, at the median window.
    pub q_step_fraction_of_peak: f64,
    /// The critic's fraction of the peak at the slowest and at the fastest window.
    pub q_step_fraction_of_peak_range: [f64; 2],
    /// Reward steps per second, the median window.
    pub reward_steps_per_s: f64,
    /// The slowest and the fastest window's reward steps per second.
    pub reward_steps_per_s_range: [f64; 2],
    /// Achieved GEMM GFLOP/s of the reward steps.
    pub reward_step_gflops: f64,
    /// Reward GFLOP/s divided by `peak_gflops`, at the median window.
    pub reward_step_fraction_of_peak: f64,
    /// The reward step's fraction of the peak at the slowest and at the fastest window.
    pub reward_step_fraction_of_peak_range: [f64; 2],
    /// GEMM peak of the pool at this thread count, measured in this run.
    pub peak_gflops: f64,
}

/// Measures BiCQL-ML's critic and reward steps (batch 256, 256×256 nets, M = 10) for `tasks`
/// on 1 thread and on all threads.
pub fn bench_irl(tasks: &[Task], steps: usize, windows: usize, mut progress: impl FnMut(&IrlBench)) -> Vec<IrlBench> {
    let config = crate::bicql::BiCqlConfig::default();
    let all = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let mut settings = vec![1];
    if all > 1 {
        settings.push(all);
    }
    let mut out = Vec::new();
    for &threads in &settings {
        let p = pool(threads);
        // The higher of the peaks measured just before and just after each task (as bench_sac).
        let measure_peak = || p.install(|| measure_gemm_peak(if threads == 1 { 1024 } else { 2048 }));
        let mut before = measure_peak();
        for &task in tasks {
            let (q, r, qf, rf) =
                p.install(|| irl_steps(task.observation_dim(), task.action_dim(), &config, steps, windows));
            let after = measure_peak();
            let peak = before.max(after);
            before = after;
            let (q_fraction, r_fraction) = (q.scaled(qf / 1e9 / peak), r.scaled(rf / 1e9 / peak));
            let row = IrlBench {
                task: task.gym_id().into(),
                threads,
                num_samples: config.num_samples,
                q_steps_per_s: q.median,
                q_steps_per_s_range: [q.min, q.max],
                q_step_gflops: q.median * qf / 1e9,
                q_step_fraction_of_peak: q_fraction.median,
                q_step_fraction_of_peak_range: [q_fraction.min, q_fraction.max],
                reward_steps_per_s: r.median,
                reward_steps_per_s_range: [r.min, r.max],
                reward_step_gflops: r.median * rf / 1e9,
                reward_step_fraction_of_peak: r_fraction.median,
                reward_step_fraction_of_peak_range: [r_fraction.min, r_fraction.max],
                peak_gflops: peak,
            };
            progress(&row);
            out.push(row);
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// BiCQL-ML
// ---------------------------------------------------------------------------------------------

/// Critic steps and reward steps per second on random data of the given sizes (over `windows`
/// windows of `steps` steps), on the current rayon pool; and their GEMM flops.
pub fn irl_steps(
    obs_dim: usize,
    act_dim: usize,
    config: &crate::bicql::BiCqlConfig,
    steps: usize,
    windows: usize,
) -> (Windows, Windows, f64, f64) {
    let mut learner = crate::bicql::BiCqlLearner::new(obs_dim, act_dim, config).expect("benchmark sizes are valid");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = config.batch_size;
    let batch = crate::bicql::Batch {
        state_actions: DMatrix::from_fn(obs_dim + act_dim, n, |_, _| rng.gen_range(-1.0..1.0)),
        next_obs: DMatrix::from_fn(obs_dim, n, |_, _| rng.gen_range(-1.0..1.0)),
        not_done: DMatrix::from_element(1, n, 1.0),
        next_actions: DMatrix::from_fn(act_dim, n, |_, _| rng.gen_range(-1.0..1.0)),
    };
    let mut best = |f: &mut dyn FnMut(&mut crate::bicql::BiCqlLearner, &mut ChaCha8Rng)| {
        time_windows(steps, windows, || f(&mut learner, &mut rng))
    };
    let q = best(&mut |l, r| {
        l.q_step(&batch, r).expect("benchmark step");
    });
    let reward = best(&mut |l, r| {
        l.reward_step(&batch, r).expect("benchmark step");
    });
    let (q_flops, reward_flops) = learner.step_flops();
    (q, reward, q_flops, reward_flops)
}

// ---------------------------------------------------------------------------------------------
// The reward learners beside BiCQL-ML
// ---------------------------------------------------------------------------------------------

/// One training step of a reward learner beside BiCQL-ML (offline IQ-Learn or CSIL), for one
/// task at one thread count.
#[derive(Debug, Clone, Serialize)]
pub struct PeerBench {
    /// `IQ-Learn` or `CSIL`.
    pub learner: String,
    /// Gymnasium's id of the task whose sizes are used, e.g. `Hopper-v4`.
    pub task: String,
    /// Threads of the rayon pool: 1 or all.
    pub threads: usize,
    /// Training steps per second, best window (the default configuration's batch and sizes).
    pub steps_per_s: f64,
    /// GEMM GFLOP of one step.
    pub gflop_per_step: f64,
    /// Achieved GEMM GFLOP/s.
    pub gflops: f64,
    /// GEMM peak of the pool at this thread count, measured in this run.
    pub peak_gflops: f64,
    /// `gflops / peak_gflops`.
    pub fraction_of_peak: f64,
}

/// Measures offline IQ-Learn's step (critic on 3 × 256 columns, actor on 2 × 256, 256×256 nets)
/// and CSIL's (1024 radial features, batch 256) for `tasks` on 1 thread and on all threads.
pub fn bench_peers(
    tasks: &[Task],
    steps: usize,
    windows: usize,
    mut progress: impl FnMut(&PeerBench),
) -> Vec<PeerBench> {
    let all = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let mut settings = vec![1];
    if all > 1 {
        settings.push(all);
    }
    let (iq, csil) = (crate::iqlearn::IqLearnConfig::default(), crate::csil::CsilConfig::default());
    let mut out = Vec::new();
    for &threads in &settings {
        let p = pool(threads);
        let peak = p.install(|| measure_gemm_peak(if threads == 1 { 1024 } else { 2048 }));
        for &task in tasks {
            let measured = [
                ("IQ-Learn", p.install(|| crate::iqlearn::bench_steps(task, &iq, steps, windows))),
                ("CSIL", p.install(|| crate::csil::bench_steps(task, &csil, steps, windows))),
            ];
            for (learner, (per_s, flops)) in measured {
                let gflops = per_s * flops / 1e9;
                let row = PeerBench {
                    learner: learner.into(),
                    task: task.gym_id().into(),
                    threads,
                    steps_per_s: per_s,
                    gflop_per_step: flops / 1e9,
                    gflops,
                    peak_gflops: peak,
                    fraction_of_peak: gflops / peak,
                };
                progress(&row);
                out.push(row);
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// The support gate in SAC's collection
// ---------------------------------------------------------------------------------------------

/// What the gated preset's reward adds to each env step SAC collects, for one task.
#[derive(Debug, Clone, Serialize)]
pub struct GateBench {
    /// Gymnasium's id of the task, e.g. `Hopper-v4`.
    pub task: String,
    /// Demonstration points the gate couples to (10 trajectories: 10,000).
    pub demonstrations: usize,
    /// Features per point: the state (or, on Ant, the state-action pair; [`crate::bicql::Preset::gate_for`]).
    pub features: usize,
    /// Env steps per second (uniform random actions, resets on termination), best window.
    pub env_steps_per_s: f64,
    /// Occupancy-gate evaluations per second (capacities reset every 1000 steps), best window.
    pub occupancy_gates_per_s: f64,
    /// Nearest-neighbour gate evaluations per second, best window.
    pub nearest_gates_per_s: f64,
    /// The occupancy gate's share of a collection step's time: t_gate / (t_env + t_gate).
    pub occupancy_share_of_collection: f64,
}

/// Measures the gated preset's per-step cost against the env step of each task, on the current
/// rayon pool (the gate is one pass over the points; it runs on the collecting thread). The
/// points are Gaussian, `demonstrations` of them in episodes of 1000 (the cost depends on their
/// number and size only); best of `windows` windows of `steps` steps each.
pub fn bench_gate(
    tasks: &[Task],
    demonstrations: usize,
    steps: usize,
    windows: usize,
    mut progress: impl FnMut(&GateBench),
) -> Result<Vec<GateBench>, bicql_envs::EnvError> {
    use crate::support::{Support, SupportFeatures};
    use bicql_envs::Env;
    let mut rows = Vec::new();
    for &task in tasks {
        let gate = crate::bicql::Preset::gate_for(Some(task));
        let dim = match gate.features {
            SupportFeatures::States => task.observation_dim(),
            SupportFeatures::StateActions => task.observation_dim() + task.action_dim(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let gaussian =
            |rng: &mut ChaCha8Rng| -> Vec<f32> { (0..dim).map(|_| rng.sample(rand_distr::StandardNormal)).collect() };
        let points: Vec<Vec<f32>> = (0..demonstrations.max(2)).map(|_| gaussian(&mut rng)).collect();
        let episodes: Vec<_> = (0..points.len()).step_by(1000).map(|s| s..(s + 1000).min(points.len())).collect();
        let support =
            Support::fit_with(&points, &episodes, gate.features, gate.width, Some(crate::bicql::EPISODE_STEPS))
                .expect("Gaussian points have a positive width");
        let queries: Vec<Vec<f32>> = (0..steps).map(|_| gaussian(&mut rng)).collect();

        let mut env = task.make()?;
        let act_dim = task.action_dim();
        let mut best_env = f64::INFINITY;
        for w in 0..windows {
            env.reset(Some(w as u64))?;
            let start = Instant::now();
            for _ in 0..steps {
                let action: Vec<f64> = (0..act_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
                let step = env.step(&action)?;
                if step.terminated || step.truncated {
                    env.reset(Some(rng.gen()))?;
                }
            }
            best_env = best_env.min(start.elapsed().as_secs_f64());
        }
        let (mut best_occupancy, mut best_nearest) = (f64::INFINITY, f64::INFINITY);
        let mut scratch = Vec::new();
        let mut sink = 0.0;
        for _ in 0..windows {
            let start = Instant::now();
            let mut remaining = support.fresh_capacity();
            for (i, q) in queries.iter().enumerate() {
                if i % crate::bicql::EPISODE_STEPS == 0 {
                    remaining = support.fresh_capacity();
                }
                sink += support.coupled_gate(q, &mut remaining, &mut scratch);
            }
            best_occupancy = best_occupancy.min(start.elapsed().as_secs_f64());
            let start = Instant::now();
            for q in &queries {
                sink += support.gate(q);
            }
            best_nearest = best_nearest.min(start.elapsed().as_secs_f64());
        }
        std::hint::black_box(sink);
        let row = GateBench {
            task: task.gym_id().into(),
            demonstrations: points.len(),
            features: dim,
            env_steps_per_s: steps as f64 / best_env,
            occupancy_gates_per_s: steps as f64 / best_occupancy,
            nearest_gates_per_s: steps as f64 / best_nearest,
            occupancy_share_of_collection: best_occupancy / (best_env + best_occupancy),
        };
        progress(&row);
        rows.push(row);
    }
    Ok(rows)
}
