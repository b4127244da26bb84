//! Offline ValueDICE: it must move the policy toward the demonstrator, and a run stopped at any
//! step resumes to the same files.

mod common;
use bicql_core::dataset::Dataset;
use bicql_core::policy::Policy;
use bicql_core::valuedice::{train, ValueDiceConfig, ValueDiceOptions};
use bicql_envs::Task;
use common::demonstrations;
use nalgebra::DMatrix;
use rand::SeedableRng;

fn dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("bicql-valuedice-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Mean squared distance of `policy`'s deterministic action from the demonstrator's on D_E.
fn action_error(policy: &Policy, data: &Dataset) -> f32 {
    let rows = data.expert_indices();
    let obs = DMatrix::from_fn(data.obs_dim, rows.len(), |r, c| data.obs(rows[c])[r]);
    let (mut tape, mut actions) = (Default::default(), DMatrix::zeros(0, 0));
    policy.act_deterministic_batch(&obs, &mut tape, &mut actions);
    (0..rows.len())
        .map(|c| (0..data.act_dim).map(|k| (actions[(k, c)] - data.action(rows[c])[k]).powi(2)).sum::<f32>())
        .sum::<f32>()
        / rows.len() as f32
}

fn config() -> ValueDiceConfig {
    ValueDiceConfig {
        steps: 1_500,
        batch_size: 64,
        policy_lr: 3e-4,
        hidden: vec![64, 64],
        eval_every: 500,
        eval_episodes: 2,
        checkpoint_every: 250,
        seed: 4,
        ..ValueDiceConfig::default()
    }
}

#[test]
fn valuedice_moves_the_policy_toward_the_demonstrator() {
    let (task, data, config) = (Task::Hopper, demonstrations(), config());
    let out = dir("learns");
    let initial = {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed);
        Policy::new(task.name(), data.obs_dim, data.act_dim, &config.hidden, &mut rng).unwrap()
    };
    let mut seen = vec![];
    let summary = train(&data, task, &config, &out, &ValueDiceOptions::default(), &mut |e| seen.push(e.step)).unwrap();
    assert_eq!(seen, vec![500, 1000, 1500]);
    assert!(summary.evals.iter().all(|e| e.objective.is_finite() && e.mean_return.is_finite()));
    let learned = Policy::load(&summary.policy_dir).unwrap();
    let (before, after) = (action_error(&initial, &data), action_error(&learned, &data));
    assert!(after < 0.5 * before, "action error on D_E: {before} at the start, {after} after ValueDICE");
    let logged = summary.evals.last().unwrap().action_mse;
    assert!((logged - after as f64).abs() < 1e-4, "the logged action error is the saved policy's: {logged} vs {after}");
    // A dataset of another task is refused, naming the dims.
    let err = train(&data, Task::HalfCheetah, &config, &dir("other"), &Default::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("dims"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_valuedice_run_stopped_anywhere_resumes_exactly() {
    let (task, data, config) = (Task::Hopper, demonstrations(), ValueDiceConfig { steps: 600, ..config() });
    let (whole, parted) = (dir("whole"), dir("parted"));
    train(&data, task, &config, &whole, &ValueDiceOptions::default(), &mut |_| {}).unwrap();
    // Stopped between checkpoints (at 400, the last one at 250): the resumed run redoes 251..400.
    let stopped = ValueDiceOptions { resume: false, stop_at: Some(400) };
    train(&data, task, &config, &parted, &stopped, &mut |_| {}).unwrap();
    assert!(!parted.join("summary.json").exists(), "an interrupted run has no summary");
    let err = train(&data, task, &config, &parted, &ValueDiceOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    let resumed = ValueDiceOptions { resume: true, stop_at: None };
    train(&data, task, &config, &parted, &resumed, &mut |_| {}).unwrap();
    for file in ["policy/policy.safetensors", "evals.csv", "summary.json"] {
        let read = |d: &std::path::Path| std::fs::read(d.join(file)).unwrap();
        if file == "summary.json" {
            // It names its own folder; the rest must match.
            let a = String::from_utf8(read(&whole)).unwrap().replace(whole.to_str().unwrap(), "OUT");
            let b = String::from_utf8(read(&parted)).unwrap().replace(parted.to_str().unwrap(), "OUT");
            assert_eq!(a, b);
        } else {
            assert_eq!(read(&whole), read(&parted), "{file} differs");
        }
    }
    let other = ValueDiceConfig { batch_size: 32, ..config.clone() };
    let err = train(&data, task, &other, &parted, &resumed, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("configuration differs"), "{err}");
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&parted);
}
