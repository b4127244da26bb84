//! Conformance to Gymnasium v4: replays every recorded episode of
//! `fixtures/gymnasium-v4/*.json` and `small/*.json` (Gymnasium 0.29.1 on MuJoCo 2.3.1,
//! which steps bit-identically to the C library 2.2.2) and requires every observation,
//! reward, info term, next state and flag to match within 1e-9 (in practice: exactly).

use bicql_envs::replay::{load_recording, replay, ReplayReport};
use bicql_envs::Task;
use std::path::PathBuf;

const TOLERANCE: f64 = 1e-9;

fn fixture(dir: &str, task: Task) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/gymnasium-v4")
        .join(dir)
        .join(format!("{}.json", task.name()))
}

fn run(dir: &str, task: Task) -> ReplayReport {
    let recording = load_recording(fixture(dir, task)).unwrap();
    let mut env = task.make().unwrap();
    let report = replay(&recording, &mut env).unwrap();
    println!(
        "{:>12} {:<6} {} episodes, {} steps: largest trajectory deviation {:.3e}, one-step {:.3e}",
        task.gym_id(),
        if dir.is_empty() { "main" } else { dir },
        report.episodes,
        report.steps,
        report.max_trajectory_deviation(),
        report.max_one_step_deviation()
    );
    for (quantity, d) in &report.trajectory {
        if d.max_abs > 0.0 {
            println!("    {quantity}: {:.3e} at episode {} step {:?}", d.max_abs, d.episode, d.step);
        }
    }
    let total: usize = recording.episodes.iter().map(|e| e.steps.len()).sum();
    assert_eq!(report.steps, total, "{task}: not every recorded step was replayed");
    assert!(report.flag_mismatches.is_empty(), "{task}: flags differ: {:?}", report.flag_mismatches);
    assert!(report.missing_info.is_empty(), "{task}: info terms differ: {:?}", report.missing_info);
    assert!(
        report.trajectory_within(TOLERANCE),
        "{task}: trajectory deviates by {:.3e} > {TOLERANCE:e}: {:#?}",
        report.max_trajectory_deviation(),
        report.trajectory
    );
    // Every quantity Gymnasium reports was compared.
    for quantity in ["obs0", "obs", "reward", "next_qpos", "next_qvel"] {
        assert!(report.trajectory[quantity].compared > 0, "{task}: {quantity} never compared");
    }
    report
}

macro_rules! conformance {
    ($($name:ident: $task:expr, $dir:expr;)*) => {$(
        #[test]
        fn $name() {
            let report = run($dir, $task);
            // From a recorded state with a cold warm start, one step stays close to the record.
            assert!(report.max_one_step_deviation() < 1e-6,
                "{}: one-step deviation {:.3e}: {:#?}", $task, report.max_one_step_deviation(), report.one_step);
        }
    )*};
}

conformance! {
    halfcheetah_uniform_actions: Task::HalfCheetah, "";
    halfcheetah_small_actions: Task::HalfCheetah, "small";
    hopper_uniform_actions: Task::Hopper, "";
    hopper_small_actions: Task::Hopper, "small";
    walker2d_uniform_actions: Task::Walker2d, "";
    walker2d_small_actions: Task::Walker2d, "small";
    ant_uniform_actions: Task::Ant, "";
    ant_small_actions: Task::Ant, "small";
}
