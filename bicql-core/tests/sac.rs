//! SAC: the update learns, α tunes itself, and a run stopped at any step resumes exactly.

mod common;
use common::{read, without_timing};

use bicql_core::replay_buffer::{Batch, ReplayBuffer};
use bicql_core::reward::EnvReward;
use bicql_core::sac::{train, SacConfig, SacLearner, TrainOptions};
use bicql_envs::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

fn tiny_config() -> SacConfig {
    SacConfig {
        total_steps: 1_200,
        learning_starts: 200,
        buffer_size: 5_000,
        batch_size: 32,
        hidden: vec![32, 32],
        eval_every: 600,
        eval_episodes: 2,
        checkpoint_every: 400,
        log_every: 100,
        seed: 7,
        ..SacConfig::default()
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bicql-sac-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn random_batch(obs_dim: usize, act_dim: usize, n: usize, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut buffer = ReplayBuffer::new(obs_dim, act_dim, n);
    for _ in 0..n {
        let obs: Vec<f64> = (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let next: Vec<f64> = (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let action: Vec<f64> = (0..act_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let reward = obs[0] + action[0];
        buffer.push(&obs, &action, reward, &next, false);
    }
    let mut batch = Batch::zeros(obs_dim, act_dim, n);
    buffer.sample_into(&mut rng, &mut batch);
    batch
}

#[test]
fn critic_fits_the_reward_and_alpha_falls_toward_the_target_entropy() {
    let config = SacConfig { gamma: 0.0, hidden: vec![64, 64], critic_lr: 1e-3, ..SacConfig::default() };
    let mut learner = SacLearner::new("test", 5, 2, &config, 0).unwrap();
    let batch = random_batch(5, 2, 128, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let first = learner.update(&batch, &mut rng).unwrap();
    let mut last = first;
    for _ in 0..300 {
        last = learner.update(&batch, &mut rng).unwrap();
    }
    // With γ = 0 the critics regress r = s₀ + a₀, a function they can fit.
    assert!(last.critic_loss < 0.1 * first.critic_loss, "critic loss {} → {}", first.critic_loss, last.critic_loss);
    // The initial policy's entropy is far above −|A| = −2, so α must have fallen.
    assert!(first.entropy > -2.0 && learner.alpha() < 0.95, "alpha {}", learner.alpha());
    assert!(learner.is_finite());
}

#[test]
fn the_actor_climbs_the_critic() {
    // Q learns r = a₀ (γ = 0); the actor should then push a₀ toward +1.
    let config = SacConfig {
        gamma: 0.0,
        hidden: vec![64, 64],
        initial_alpha: 0.01,
        autotune_alpha: false,
        ..SacConfig::default()
    };
    let mut learner = SacLearner::new("test", 3, 2, &config, 0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut buffer = ReplayBuffer::new(3, 2, 4096);
    for _ in 0..4096 {
        let obs: Vec<f64> = (0..3).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let action: Vec<f64> = (0..2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        buffer.push(&obs, &action, action[0], &obs, true);
    }
    let mut batch = Batch::zeros(3, 2, 256);
    for _ in 0..1500 {
        buffer.sample_into(&mut rng, &mut batch);
        learner.update(&batch, &mut rng).unwrap();
    }
    let mut tape = bicql_core::nn::MlpTape::default();
    let mean_a0: f64 = (0..20)
        .map(|i| learner.actor.act_deterministic(&[i as f64 / 20.0 - 0.5, 0.1, -0.2], &mut tape)[0])
        .sum::<f64>()
        / 20.0;
    assert!(mean_a0 > 0.8, "the actor did not learn to maximise Q: mean a₀ = {mean_a0}");
}

#[test]
fn a_run_stopped_anywhere_resumes_exactly() {
    let task = Task::Hopper;
    let config = tiny_config();
    let whole = scratch("whole");
    let summary = train(task, &config, &mut EnvReward, &whole, &TrainOptions::default(), &mut |_| {}).unwrap();
    assert!(summary.finished && summary.env_steps == 1_200 && summary.episodes > 5);
    assert_eq!(summary.last_eval.unwrap().0, 1_200);

    // Killed at step 1000: the last checkpoint is at 800, and logs up to 1000 were written.
    let parted = scratch("parted");
    let stopped = TrainOptions { resume: false, stop_at: Some(1_000) };
    let partial = train(task, &config, &mut EnvReward, &parted, &stopped, &mut |_| {}).unwrap();
    assert!(!partial.finished && partial.env_steps == 1_000);
    assert!(!parted.join("policy").exists());
    let resumed = TrainOptions { resume: true, stop_at: None };
    let summary2 = train(task, &config, &mut EnvReward, &parted, &resumed, &mut |_| {}).unwrap();
    assert!(summary2.finished);
    assert_eq!(summary2.last_eval, summary.last_eval);
    assert_eq!(summary2.best_eval, summary.best_eval);
    assert_eq!(
        std::fs::read(whole.join("policy/policy.safetensors")).unwrap(),
        std::fs::read(parted.join("policy/policy.safetensors")).unwrap()
    );
    assert_eq!(read(&whole.join("episodes.csv")), read(&parted.join("episodes.csv")));
    assert_eq!(without_timing(&read(&whole.join("evals.csv")), 1), without_timing(&read(&parted.join("evals.csv")), 1));
    assert_eq!(without_timing(&read(&whole.join("train.csv")), 3), without_timing(&read(&parted.join("train.csv")), 3));
    // Experts and medium policies are picked from the snapshots and measured afresh.
    let shipped_dir = whole.join("shipped");
    let shipped = bicql_core::experts::ship(&whole, task, 2, &shipped_dir, vec!["test".into()]).unwrap();
    assert!(shipped.expert.env_steps > 0);
    assert!(shipped.medium.env_steps <= shipped.expert.env_steps);
    assert_eq!(bicql_core::experts::load_returns(&shipped_dir).unwrap().expert.mean_return, shipped.expert.mean_return);
    let expert = bicql_core::policy::Policy::load(&shipped_dir.join("expert")).unwrap();
    let again = bicql_core::eval::evaluate_summary(&expert, task, 2, bicql_core::experts::SHIP_SEED_BASE).unwrap();
    assert_eq!(again.mean_return, shipped.expert.mean_return, "the shipped number is reproducible");
    tensorboard_files_hold_the_logs_once(&whole, &parted);
    let checkpoint = read(&parted.join("checkpoints/LATEST"));
    assert_eq!(checkpoint.trim(), "step_0000001200");

    // A second start into a used folder is refused; a resume with another config too.
    let err = train(task, &config, &mut EnvReward, &parted, &TrainOptions::default(), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    let other = SacConfig { batch_size: 64, ..config.clone() };
    let err = train(task, &other, &mut EnvReward, &parted, &resumed, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("configuration differs"), "{err}");
    std::fs::remove_dir_all(&whole).unwrap();
    std::fs::remove_dir_all(&parted).unwrap();
}

/// A run killed before its first checkpoint has written logs but left nothing to resume from; started again in the
/// same folder (as `bicql run` restarts such a stage) it must write the logs of one run, not append a second run's.
#[test]
fn a_run_killed_before_its_first_checkpoint_starts_again_with_clean_logs() {
    let task = Task::Hopper;
    let config = SacConfig { total_steps: 800, eval_every: 200, checkpoint_every: 600, ..tiny_config() };
    let whole = scratch("clean-whole");
    train(task, &config, &mut EnvReward, &whole, &TrainOptions::default(), &mut |_| {}).unwrap();
    let killed = scratch("clean-killed");
    let early = TrainOptions { resume: false, stop_at: Some(500) };
    train(task, &config, &mut EnvReward, &killed, &early, &mut |_| {}).unwrap();
    // Stopped as if killed at step 500, before step 600's checkpoint: nothing to resume from.
    assert!(!killed.join("checkpoints/LATEST").exists());
    assert!(read(&killed.join("evals.csv")).lines().count() > 1, "the killed run wrote evaluations");
    train(task, &config, &mut EnvReward, &killed, &TrainOptions::default(), &mut |_| {}).unwrap();
    for (file, timing) in [("evals.csv", 1), ("train.csv", 3)] {
        assert_eq!(
            without_timing(&read(&whole.join(file)), timing),
            without_timing(&read(&killed.join(file)), timing),
            "{file}"
        );
    }
    assert_eq!(read(&whole.join("episodes.csv")), read(&killed.join("episodes.csv")));
    std::fs::remove_dir_all(&whole).unwrap();
    std::fs::remove_dir_all(&killed).unwrap();
}

/// The TensorBoard files of the uninterrupted run hold its logs' scalars at their steps, and the
/// killed-and-resumed run's files (two: one per process) hold exactly the same ones, none twice.
fn tensorboard_files_hold_the_logs_once(whole: &std::path::Path, parted: &std::path::Path) {
    use bicql_core::tensorboard::read_scalars;
    let scalars = read_scalars(whole).unwrap();
    let steps_of = |tag: &str| scalars.iter().filter(|s| s.tag == tag).map(|s| s.step).collect::<Vec<_>>();
    assert_eq!(steps_of("train/critic_loss"), (1..=12).map(|i| i * 100).collect::<Vec<i64>>());
    assert_eq!(steps_of("train/alpha").len(), 12);
    assert_eq!(steps_of("perf/updates_per_s").len(), 12);
    assert_eq!(steps_of("eval/mean_return"), [600, 1200]);
    // One value per row of the CSV logs, equal to it (as f32).
    let evals: Vec<f32> =
        read(&whole.join("evals.csv")).lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    let tb_evals: Vec<f32> = scalars.iter().filter(|s| s.tag == "eval/mean_return").map(|s| s.value).collect();
    assert_eq!(tb_evals, evals);
    let episodes: Vec<(i64, f32)> = read(&whole.join("episodes.csv"))
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[2].parse().unwrap())
        })
        .collect();
    let tb_episodes: Vec<(i64, f32)> =
        scalars.iter().filter(|s| s.tag == "episode/true_return").map(|s| (s.step, s.value)).collect();
    assert_eq!(tb_episodes, episodes);
    // Killed at 1000 after the checkpoint at 800, resumed: the same scalars (timings aside).
    let learned = |dir: &std::path::Path| -> Vec<(String, i64, u32)> {
        read_scalars(dir)
            .unwrap()
            .into_iter()
            .filter(|s| !s.tag.starts_with("perf/"))
            .map(|s| (s.tag, s.step, s.value.to_bits()))
            .collect()
    };
    assert_eq!(learned(parted), learned(whole));
    let files = std::fs::read_dir(parted.join("tensorboard")).unwrap().count();
    assert_eq!(files, 2, "one event file per process");
}

#[test]
fn a_second_process_on_the_same_folder_is_refused_and_nothing_is_written() {
    let dir = scratch("locked");
    // Another process's hold is what this models: the lock is per open file, like a second process's.
    let held = bicql_core::store::OutputLock::acquire(&dir).unwrap();
    let mut reward = EnvReward;
    let err = train(Task::Hopper, &tiny_config(), &mut reward, &dir, &TrainOptions::default(), &mut |_| {})
        .expect_err("a locked folder must be refused");
    let message = err.to_string();
    assert!(message.contains("in use by another bicql process"), "{message}");
    assert!(message.contains(&format!("pid {}", std::process::id())), "{message}");
    assert!(!dir.join("config.json").exists() && !dir.join("train.csv").exists(), "the refused run wrote files");
    drop(held);
    let config = SacConfig { total_steps: 300, learning_starts: 100, ..tiny_config() };
    train(Task::Hopper, &config, &mut reward, &dir, &TrainOptions::default(), &mut |_| {})
        .expect("free once the holder is gone");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `initial_policy` + `actor_warmup` (a diagnostic): the run starts its actor from the given policy,
/// its actor stays that policy while the critics learn, and moves after.
#[test]
fn a_run_from_an_initial_policy_keeps_it_through_the_warmup_and_then_learns() {
    let task = Task::Hopper;
    let expert_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/policies/hopper/expert");
    let expert = bicql_core::policy::Policy::load(&expert_dir).unwrap();
    let config = SacConfig {
        total_steps: 600,
        hidden: vec![256, 256],
        initial_policy: Some(expert_dir.clone()),
        actor_warmup: 400,
        eval_every: 600,
        eval_episodes: 1,
        checkpoint_every: 600,
        ..tiny_config()
    };
    let held = scratch("initial-held");
    let summary = train(task, &config, &mut EnvReward, &held, &TrainOptions::default(), &mut |_| {}).unwrap();
    let saved = bicql_core::policy::Policy::load(&held.join("policy")).unwrap();
    assert_eq!(saved.net.named_tensors(), expert.net.named_tensors(), "the actor moved during the warm-up");
    // It acts as the shipped expert (3215.6 over 50 episodes), not as a fresh actor.
    assert!(summary.last_eval.unwrap().1 > 2500.0, "{:?}", summary.last_eval);
    let text = read(&held.join("config.json"));
    assert!(text.contains("\"actor_warmup\": 400") && text.contains("initial_policy"), "{text}");

    // Without the warm-up the actor learns from the first update past learning_starts.
    let moving = scratch("initial-moving");
    let config = SacConfig { actor_warmup: 0, ..config };
    train(task, &config, &mut EnvReward, &moving, &TrainOptions::default(), &mut |_| {}).unwrap();
    let saved = bicql_core::policy::Policy::load(&moving.join("policy")).unwrap();
    assert_ne!(saved.net.named_tensors(), expert.net.named_tensors());
    // A policy of other sizes is refused, naming the field and the fix.
    let other = SacConfig { hidden: vec![32, 32], ..config };
    let err = train(task, &other, &mut EnvReward, &scratch("initial-sizes"), &TrainOptions::default(), &mut |_| {})
        .unwrap_err();
    assert!(err.to_string().contains("initial_policy") && err.to_string().contains("hidden"), "{err}");
    // Neither field is written for a run without them (earlier runs' files are unchanged).
    let plain = serde_json::to_string(&SacConfig::default()).unwrap();
    assert!(!plain.contains("initial_policy") && !plain.contains("actor_warmup"), "{plain}");
    std::fs::remove_dir_all(&held).unwrap();
    std::fs::remove_dir_all(&moving).unwrap();
}
