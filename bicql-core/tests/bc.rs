//! Behavioural cloning: it must fit the demonstrator's actions, write a policy `bicql eval`
//! can load, and give the same files for the same seed.

use bicql_core::bc::{train, BcConfig};
use bicql_core::dataset::{generate, Behaviour};
use bicql_core::policy::Policy;
use bicql_envs::Task;
use nalgebra::DMatrix;
use rand::SeedableRng;

#[test]
fn bc_fits_the_demonstrator_and_is_reproducible() {
    let task = Task::Hopper;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let demonstrator = Policy::new(task.name(), task.observation_dim(), task.action_dim(), &[32], &mut rng).unwrap();
    let behaviours = [(Behaviour::Policy { name: "expert", policy: &demonstrator }, true), (Behaviour::Random, false)];
    let data = generate(task, &behaviours, 4, 2, "mixed").unwrap();
    let config = BcConfig {
        steps: 600,
        batch_size: 64,
        lr: 1e-3,
        hidden: vec![64, 64],
        eval_every: 200,
        eval_episodes: 2,
        seed: 4,
    };
    let dir = |name: &str| std::env::temp_dir().join(format!("bicql-bc-{}-{name}", std::process::id()));
    let mut seen = vec![];
    let summary = train(&data, task, &config, &dir("a"), &mut |e| seen.push(e.step)).unwrap();
    assert_eq!(seen, vec![200, 400, 600]);
    let e = &summary.evals;
    assert!(e[2].loss < e[0].loss, "the action error fell: {e:?}");
    assert!(e.iter().all(|e| e.mean_return.is_finite() && e.mean_length >= 1.0));
    assert_eq!(summary.expert_transitions, data.expert_indices().len());

    // The saved policy acts like the demonstrator on the expert states (its mean action).
    let policy = Policy::load(&summary.policy_dir).unwrap();
    let rows = data.expert_indices();
    let obs = DMatrix::from_fn(data.obs_dim, rows.len(), |r, c| data.obs(rows[c])[r]);
    let (mut tape, mut actions) = (Default::default(), DMatrix::zeros(0, 0));
    policy.act_deterministic_batch(&obs, &mut tape, &mut actions);
    let mse = (0..rows.len())
        .map(|c| (0..data.act_dim).map(|k| (actions[(k, c)] - data.action(rows[c])[k]).powi(2)).sum::<f32>())
        .sum::<f32>()
        / rows.len() as f32;
    assert!((mse as f64 - e[2].loss).abs() < 0.5 * e[2].loss + 0.02, "MSE on D_E {mse} vs last batch {}", e[2].loss);

    // Same seed, same files.
    train(&data, task, &config, &dir("b"), &mut |_| {}).unwrap();
    for file in ["policy/policy.safetensors", "evals.csv"] {
        assert_eq!(std::fs::read(dir("a").join(file)).unwrap(), std::fs::read(dir("b").join(file)).unwrap(), "{file}");
    }
    // A dataset of another task is refused, naming the dims.
    let err = train(&data, Task::HalfCheetah, &config, &dir("c"), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("dims"), "{err}");
    for name in ["a", "b", "c"] {
        let _ = std::fs::remove_dir_all(dir(name));
    }
}
