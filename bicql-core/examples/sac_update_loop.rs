//! SAC updates back to back for a few seconds on a pool of T threads (a task's dimensions, batch 256, the default
//! nets): a driver to profile `SacLearner::update` alone, without the benchmark's other settings around it.
//!
//! ```sh
//! cargo build --release -p bicql-core --example sac_update_loop
//! target/release/examples/sac_update_loop hopper 2 6          # task, threads, seconds: prints updates/s
//! perf record -F 1000 --call-graph dwarf,16384 target/release/examples/sac_update_loop hopper 2 6
//! ```
//!
//! docs/benchmarks.md ("Where the second thread waits") reads such a profile.
use bicql_core::replay_buffer::{Batch, ReplayBuffer};
use bicql_core::sac::{SacConfig, SacLearner};
use bicql_envs::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn main() -> Result<(), String> {
    let usage = "usage: sac_update_loop TASK THREADS SECONDS";
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [task, threads, seconds] = args.as_slice() else { return Err(usage.into()) };
    let task: Task = task.parse().map_err(|e| format!("{e} ({usage})"))?;
    let threads: usize = threads.parse().map_err(|_| format!("THREADS is a count ({usage})"))?;
    let seconds: f64 = seconds.parse().map_err(|_| format!("SECONDS is a number ({usage})"))?;
    let (o, a) = (task.observation_dim(), task.action_dim());
    let config = SacConfig::default();
    let mut learner = SacLearner::new(task.name(), o, a, &config, 0).map_err(|e| e.to_string())?;
    // A replay buffer of random transitions: the update's cost does not depend on the values.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut buffer = ReplayBuffer::new(o, a, 4096);
    for _ in 0..4096 {
        let obs: Vec<f64> = (0..o).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let action: Vec<f64> = (0..a).map(|_| rng.gen_range(-1.0..1.0)).collect();
        buffer.push(&obs, &action, rng.gen_range(-1.0..1.0), &obs, rng.gen_bool(0.01));
    }
    let mut batch = Batch::zeros(o, a, config.batch_size);
    buffer.sample_into(&mut rng, &mut batch);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| e.to_string())?;
    pool.install(|| {
        let start = Instant::now();
        let mut updates = 0u64;
        while start.elapsed().as_secs_f64() < seconds {
            learner.update(&batch, &mut rng).map_err(|e| e.to_string())?;
            updates += 1;
        }
        println!("{task}, {threads} thread(s): {:.1} updates/s", updates as f64 / start.elapsed().as_secs_f64());
        Ok(())
    })
}
