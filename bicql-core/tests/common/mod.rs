//! What the learners' tests share: a demonstrator with a distinctive, nearly constant action, and
//! readers of run files. (Each test crate uses some of it.)
#![allow(dead_code)]

use bicql_core::dataset::{generate, Behaviour, Dataset};
use bicql_core::policy::Policy;
use bicql_envs::Task;
use rand::SeedableRng;

/// The demonstrator's action (a fresh policy acts near 0).
pub const TARGET: [f32; 3] = [0.7, -0.6, 0.5];

/// 8 Hopper episodes of a demonstrator whose small last layer puts its mean at `TARGET` and its
/// log-std at −4, all marked expert.
pub fn demonstrations() -> Dataset {
    let task = Task::Hopper;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut demonstrator =
        Policy::new(task.name(), task.observation_dim(), task.action_dim(), &[32], &mut rng).unwrap();
    let last = demonstrator.net.layers.last_mut().unwrap();
    last.weight *= 0.05;
    for (k, target) in TARGET.iter().enumerate() {
        last.bias[k] = target.atanh();
        last.bias[3 + k] = -4.0;
    }
    generate(task, &[(Behaviour::Policy { name: "expert", policy: &demonstrator }, true)], 8, 2, "expert").unwrap()
}

/// A run file's text; the panic names the file.
pub fn read(path: &std::path::Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A CSV without its timing columns (the last `timing` ones), which differ between runs.
pub fn without_timing(text: &str, timing: usize) -> Vec<String> {
    text.lines()
        .map(|l| {
            let fields: Vec<&str> = l.split(',').collect();
            fields[..fields.len() - timing].join(",")
        })
        .collect()
}
