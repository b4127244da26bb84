//! How fast the tasks step, against MuJoCo itself, measured in one run.
//!
//! For each task, the env runs a fixed sequence of uniform random actions (resetting when an
//! episode ends), and a bare loop of `frame_skip` × `mj_step` on the same model replays the
//! very same actions and the same resets. Their ratio is the cost of everything the env adds
//! (the error guard, observation, reward, checks). Runs alternate and the best of each is
//! kept, which filters out the other core's noise.

use crate::env::{Env, EnvError};
use crate::sim::Data;
use crate::tasks::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// Benchmark settings.
#[derive(Debug, Clone)]
pub struct EnvBenchConfig {
    /// Env steps per timed run.
    pub steps: usize,
    /// Timed runs of each kind (env, bare loop); the best is reported.
    pub repeats: usize,
    /// Sizes of the env batches stepped in parallel on the current rayon pool.
    pub parallel_envs: Vec<usize>,
}

impl Default for EnvBenchConfig {
    fn default() -> Self {
        EnvBenchConfig { steps: 20_000, repeats: 3, parallel_envs: vec![2, 8] }
    }
}

/// One task's numbers.
#[derive(Debug, Clone, Serialize)]
pub struct TaskBench {
    /// Gymnasium's id of the task, e.g. `Hopper-v4`.
    pub task: String,
    /// MuJoCo steps per env step.
    pub frame_skip: usize,
    /// Env steps per second of one env on one thread.
    pub env_steps_per_s: f64,
    /// The same in the bare loop: `frame_skip` mj_step calls per "step".
    pub bare_steps_per_s: f64,
    /// Bare `mj_step` calls per second (`bare_steps_per_s × frame_skip`).
    pub mj_step_per_s: f64,
    /// env / bare: 1.0 means the env adds nothing.
    pub ratio: f64,
    /// Env steps per second of N envs stepped in parallel.
    pub parallel: Vec<ParallelBench>,
}

/// Throughput of a batch of envs on the rayon pool.
#[derive(Debug, Clone, Serialize)]
pub struct ParallelBench {
    /// Envs in the batch, stepped in parallel.
    pub envs: usize,
    /// Threads of the rayon pool it ran on.
    pub threads: usize,
    /// Env steps per second, summed over the batch.
    pub env_steps_per_s: f64,
}

/// The whole benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct EnvBenchReport {
    /// Threads of the rayon pool the benchmark ran on.
    pub threads: usize,
    /// Env steps per timed run ([`EnvBenchConfig::steps`]).
    pub steps_per_run: usize,
    /// One entry per task benchmarked, in the order asked for.
    pub tasks: Vec<TaskBench>,
}

/// The action sequence and the resets one env run went through, to replay in the bare loop.
struct Script {
    actions: Vec<Vec<f64>>,
    /// (step index, qpos, qvel) of every reset, the first at index 0.
    resets: Vec<(usize, Vec<f64>, Vec<f64>)>,
}

fn random_actions(dim: usize, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| (0..dim).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect()
}

/// Where an episode was reset: the step index and the state (qpos, qvel) it was reset to.
type Reset = (usize, Vec<f64>, Vec<f64>);

/// Steps the env through `actions`, resetting when an episode ends; returns the seconds taken.
fn time_env(task: Task, actions: &[Vec<f64>], record: Option<&mut Vec<Reset>>) -> Result<f64, EnvError> {
    let mut env = task.make()?;
    let mut resets = Vec::new();
    let mut seed = 0;
    env.reset(Some(seed))?;
    resets.push((0, env.data().qpos().to_vec(), env.data().qvel().to_vec()));
    let start = Instant::now();
    for (i, action) in actions.iter().enumerate() {
        let step = env.step(action)?;
        if step.done() {
            seed += 1;
            env.reset(Some(seed))?;
            if i + 1 < actions.len() {
                resets.push((i + 1, env.data().qpos().to_vec(), env.data().qvel().to_vec()));
            }
        }
        std::hint::black_box(&step.obs);
    }
    let seconds = start.elapsed().as_secs_f64();
    if let Some(out) = record {
        *out = resets;
    }
    Ok(seconds)
}

/// The bare loop: the same actions and resets, `frame_skip` × `mj_step` per step.
fn time_bare(task: Task, script: &Script) -> Result<f64, EnvError> {
    let env = task.make()?;
    let mut data = Data::new(env.data().model().clone())?;
    let frame_skip = task.frame_skip();
    let mut next_reset = 0;
    let start = Instant::now();
    for (i, action) in script.actions.iter().enumerate() {
        if next_reset < script.resets.len() && script.resets[next_reset].0 == i {
            let (_, qpos, qvel) = &script.resets[next_reset];
            data.reset()?;
            data.set_state(qpos, qvel)?;
            data.forward()?;
            next_reset += 1;
        }
        data.ctrl_mut().copy_from_slice(action);
        data.bare_mj_step_loop(frame_skip);
    }
    std::hint::black_box(data.qpos());
    Ok(start.elapsed().as_secs_f64())
}

fn time_parallel(task: Task, envs: usize, steps_per_env: usize) -> Result<f64, EnvError> {
    let mut batch: Vec<_> = (0..envs).map(|_| task.make()).collect::<Result<_, _>>()?;
    let actions = random_actions(task.action_dim(), 1000, 7);
    for (i, env) in batch.iter_mut().enumerate() {
        env.reset(Some(i as u64))?;
    }
    let start = Instant::now();
    batch.par_iter_mut().enumerate().try_for_each(|(i, env)| -> Result<(), EnvError> {
        let mut seed = i as u64;
        for t in 0..steps_per_env {
            if env.step(&actions[t % actions.len()])?.done() {
                seed += envs as u64;
                env.reset(Some(seed))?;
            }
        }
        Ok(())
    })?;
    Ok(start.elapsed().as_secs_f64())
}

/// Benchmarks one task.
pub fn bench_task(task: Task, config: &EnvBenchConfig) -> Result<TaskBench, EnvError> {
    let actions = random_actions(task.action_dim(), config.steps, 1);
    let mut resets = Vec::new();
    // Warm-up run, which also records the resets for the bare loop.
    time_env(task, &actions, Some(&mut resets))?;
    let script = Script { actions, resets };
    let (mut best_env, mut best_bare) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..config.repeats.max(1) {
        best_env = best_env.min(time_env(task, &script.actions, None)?);
        best_bare = best_bare.min(time_bare(task, &script)?);
    }
    let n = config.steps as f64;
    let threads = rayon::current_num_threads();
    let mut parallel = Vec::new();
    for &envs in &config.parallel_envs {
        let steps_per_env = (config.steps / envs).max(1);
        let seconds = (0..config.repeats.max(1))
            .map(|_| time_parallel(task, envs, steps_per_env))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        parallel.push(ParallelBench { envs, threads, env_steps_per_s: (steps_per_env * envs) as f64 / seconds });
    }
    Ok(TaskBench {
        task: task.gym_id().to_string(),
        frame_skip: task.frame_skip(),
        env_steps_per_s: n / best_env,
        bare_steps_per_s: n / best_bare,
        mj_step_per_s: n * task.frame_skip() as f64 / best_bare,
        ratio: best_bare / best_env,
        parallel,
    })
}

/// Benchmarks every task in `tasks`, calling `progress` after each.
pub fn bench_envs(
    tasks: &[Task],
    config: &EnvBenchConfig,
    mut progress: impl FnMut(&TaskBench),
) -> Result<EnvBenchReport, EnvError> {
    let mut results = Vec::new();
    for &task in tasks {
        let result = bench_task(task, config)?;
        progress(&result);
        results.push(result);
    }
    Ok(EnvBenchReport { threads: rayon::current_num_threads(), steps_per_run: config.steps, tasks: results })
}
