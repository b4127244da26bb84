//! SAC with demonstrations mixed into its batches (`SacConfig::demonstration_share`): which rows,
//! paid what, a stateful reward left undisturbed, exact resume, and the refusals.

mod common;
use common::{read, without_timing};

use bicql_core::dataset::{generate, Behaviour, Dataset};
use bicql_core::nn::{Activation, Init, Mlp, NamedTensor};
use bicql_core::policy::Policy;
use bicql_core::replay_buffer::Batch;
use bicql_core::reward::{RewardModel, RewardScaling, RewardSource};
use bicql_core::sac::{train, train_with_demonstrations, Demonstrations, SacConfig, TrainOptions};
use bicql_core::support::SupportFeatures;
use bicql_envs::Task;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

const TASK: Task = Task::Hopper;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bicql-sac-demos-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Random episodes (not expert) then episodes of a fresh policy (expert), with true rewards
/// that no learner may see (huge, so a leak would show).
fn mixed_demonstrations() -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let policy = Policy::new(TASK.name(), TASK.observation_dim(), TASK.action_dim(), &[16], &mut rng).unwrap();
    let behaviours = [(Behaviour::Random, false), (Behaviour::Policy { name: "expert", policy: &policy }, true)];
    let mut data = generate(TASK, &behaviours, 3, 4, "mixed").unwrap();
    data.rewards.iter_mut().for_each(|r| *r = 1e6);
    data
}

fn small_config(share: f64) -> SacConfig {
    SacConfig {
        total_steps: 400,
        learning_starts: 200,
        buffer_size: 5_000,
        batch_size: 32,
        hidden: vec![16, 16],
        eval_every: 0,
        checkpoint_every: 0,
        log_every: 100,
        seed: 5,
        demonstration_share: share,
        ..SacConfig::default()
    }
}

fn demos(data: &Dataset) -> Option<Demonstrations<'_>> {
    Some(Demonstrations { data, name: "test.hdf5" })
}

/// What a reward was asked, in order.
#[derive(Debug, Clone, PartialEq)]
enum Call {
    EpisodeStart,
    Reward { obs: Vec<f64>, action: Vec<f64>, env_reward: f64, paid: f64 },
}

/// A reward with a per-episode state (the step within the episode counts), that records every
/// call and every batch it is asked to relabel (without changing it).
#[derive(Default)]
struct Recorder {
    step_in_episode: u32,
    calls: Vec<Call>,
    batches: Vec<Batch>,
}

impl Recorder {
    fn pay(obs: &[f64], step_in_episode: u32, env_reward: f64) -> f64 {
        0.5 * obs[1] + step_in_episode as f64 + env_reward
    }
}

impl RewardSource for Recorder {
    fn describe(&self) -> String {
        "a recording reward".into()
    }

    fn reward(&mut self, obs: &[f64], action: &[f64], _next_obs: &[f64], env_reward: f64) -> f64 {
        let paid = Recorder::pay(obs, self.step_in_episode, env_reward);
        self.step_in_episode += 1;
        self.calls.push(Call::Reward { obs: obs.to_vec(), action: action.to_vec(), env_reward, paid });
        paid
    }

    fn episode_start(&mut self) {
        self.step_in_episode = 0;
        self.calls.push(Call::EpisodeStart);
    }

    fn relabel(&mut self, batch: &mut Batch) {
        self.batches.push(batch.clone());
    }
}

fn widen(xs: &[f32]) -> Vec<f64> {
    xs.iter().map(|&x| x as f64).collect()
}

/// The dataset row whose (s, a, s') column `j` of `batch` is, if any.
fn row_of(data: &Dataset, batch: &Batch, j: usize) -> Option<usize> {
    (0..data.len()).find(|&i| {
        batch.obs.column(j).iter().eq(data.obs(i))
            && batch.actions.column(j).iter().eq(data.action(i))
            && batch.next_obs.column(j).iter().eq(data.next_obs(i))
    })
}

#[test]
fn the_last_rows_of_every_batch_are_expert_transitions_paid_the_runs_reward() {
    let data = mixed_demonstrations();
    let expert = data.expert_indices();
    assert!(expert.len() > 20 && expert.len() < data.len(), "{} of {}", expert.len(), data.len());
    let config = small_config(0.25);
    let k = config.demonstration_rows();
    assert_eq!(k, 8);
    let out = scratch("composition");
    let mut reward = Recorder::default();
    train_with_demonstrations(TASK, &config, &mut reward, demos(&data), &out, &TrainOptions::default(), &mut |_| {})
        .unwrap();

    // The demonstrations are paid first, episode by episode, in order, with a true reward of 0;
    // the reward is then left at an episode start, before the first env episode's own.
    let mut expected = vec![f64::NAN; data.len()];
    let mut calls = reward.calls.iter();
    for episode in data.episodes().into_iter().filter(|e| data.is_expert[e.start]) {
        assert_eq!(calls.next(), Some(&Call::EpisodeStart));
        for (t, i) in episode.enumerate() {
            let obs = widen(data.obs(i));
            let paid = Recorder::pay(&obs, t as u32, 0.0);
            let call = Call::Reward { obs, action: widen(data.action(i)), env_reward: 0.0, paid };
            assert_eq!(calls.next(), Some(&call), "expert row {i}");
            expected[i] = paid;
        }
    }
    assert_eq!(calls.next(), Some(&Call::EpisodeStart), "left at an episode start");
    assert_eq!(calls.next(), Some(&Call::EpisodeStart), "the first env episode starts");
    assert!(matches!(calls.next(), Some(Call::Reward { .. })));

    // One batch per update; relabel sees the whole batch (so DAC relabels the demonstration rows).
    assert_eq!(reward.batches.len(), 200);
    let mut drawn = std::collections::BTreeSet::new();
    for batch in &reward.batches {
        assert_eq!(batch.len(), 32);
        for j in 0..32 - k {
            assert_eq!(row_of(&data, batch, j), None, "column {j} comes from the replay buffer");
        }
        for j in 32 - k..32 {
            let i = row_of(&data, batch, j).unwrap_or_else(|| panic!("column {j} is no demonstration"));
            assert!(data.is_expert[i], "row {i} is not an expert transition");
            assert_eq!(batch.rewards[j], expected[i] as f32, "row {i} is paid the run's reward");
            assert_ne!(batch.rewards[j], data.rewards[i], "never the true reward");
            assert_eq!(batch.terminals[j], data.terminals[i] as u8 as f32, "row {i}'s terminal flag");
            drawn.insert(i);
        }
    }
    // 1,600 uniform draws from the expert rows reach nearly all of them.
    assert!(drawn.len() * 10 >= expert.len() * 9, "{} of {} expert rows drawn", drawn.len(), expert.len());
    // The config records the share; the description the demonstrations.
    let saved: serde_json::Value = bicql_core::store::read_json(&out.join("config.json")).unwrap();
    assert_eq!(saved["config"]["demonstration_share"], 0.25);
    assert!(saved["demonstrations"].as_str().unwrap().starts_with(&format!("{} expert transitions", expert.len())));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn with_a_share_of_0_the_demonstrations_are_not_read_and_the_run_is_unchanged() {
    let data = mixed_demonstrations();
    let config = small_config(0.0);
    let (plain, given) = (scratch("share0-plain"), scratch("share0-given"));
    let mut a = Recorder::default();
    train(TASK, &config, &mut a, &plain, &TrainOptions::default(), &mut |_| {}).unwrap();
    let mut b = Recorder::default();
    train_with_demonstrations(TASK, &config, &mut b, demos(&data), &given, &TrainOptions::default(), &mut |_| {})
        .unwrap();
    assert_eq!(a.calls, b.calls);
    assert_eq!(a.batches, b.batches);
    assert_eq!(
        std::fs::read(plain.join("policy/policy.safetensors")).unwrap(),
        std::fs::read(given.join("policy/policy.safetensors")).unwrap()
    );
    // config.json is as it was before the option existed: no demonstration_share field.
    let text = std::fs::read_to_string(given.join("config.json")).unwrap();
    assert!(!text.contains("demonstration"), "{text}");
    assert_eq!(text, std::fs::read_to_string(plain.join("config.json")).unwrap());
    std::fs::remove_dir_all(&plain).unwrap();
    std::fs::remove_dir_all(&given).unwrap();
}

/// A reward gated by the occupancy of the demonstrations (a per-episode state that paying uses
/// up: 5 agent steps' worth of capacity per episode, so paying the demonstrations exhausts it).
fn occupancy_reward(data: &Dataset) -> RewardModel {
    let (o, a) = (data.obs_dim, data.act_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let net = Mlp::new(&[o + a, 16, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    let support = RewardModel::demonstration_support(data, SupportFeatures::States, 1.0, Some(5));
    assert!(support.is_some());
    RewardModel::fitted(net, Some(TASK.name()), serde_json::json!({}), data)
        .scaled(RewardScaling::NonNegative)
        .with_support(support)
}

/// A reward that records what it pays for each env transition, around another one.
struct Paid<R> {
    inner: R,
    paid: Vec<(Vec<f64>, Vec<f64>, f64)>,
}

impl<R: RewardSource> RewardSource for Paid<R> {
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn reward(&mut self, obs: &[f64], action: &[f64], next_obs: &[f64], env_reward: f64) -> f64 {
        let r = self.inner.reward(obs, action, next_obs, env_reward);
        self.paid.push((obs.to_vec(), action.to_vec(), r));
        r
    }
    fn episode_start(&mut self) {
        self.inner.episode_start()
    }
    fn checkpoint(&self) -> Option<(Vec<NamedTensor>, serde_json::Value)> {
        self.inner.checkpoint()
    }
    fn restore(&mut self, tensors: &[NamedTensor], state: &serde_json::Value) -> Result<(), String> {
        self.inner.restore(tensors, state)
    }
}

#[test]
fn an_occupancy_gated_reward_pays_the_first_episode_as_without_demonstrations() {
    let data = mixed_demonstrations();
    let expert_rows = data.expert_indices().len();
    let config = SacConfig { total_steps: 300, learning_starts: 290, ..small_config(0.0) };
    let run = |share: f64, name: &str| {
        let out = scratch(name);
        let mut reward = Paid { inner: occupancy_reward(&data), paid: Vec::new() };
        let config = SacConfig { demonstration_share: share, ..config.clone() };
        train_with_demonstrations(
            TASK,
            &config,
            &mut reward,
            demos(&data),
            &out,
            &TrainOptions::default(),
            &mut |_| {},
        )
        .unwrap();
        std::fs::remove_dir_all(&out).unwrap();
        reward.paid
    };
    let without = run(0.0, "occupancy-without");
    let with = run(0.25, "occupancy-with");
    assert_eq!(without.len(), 300);
    assert_eq!(with.len(), expert_rows + 300, "the demonstrations are paid once, before the env steps");
    // Random actions until learning starts (the policy acts after its first update, which the
    // demonstrations change): the same transitions, paid the same, bit for bit (the first
    // episode and those after it).
    let differ = with[expert_rows..].iter().zip(&without).position(|(w, o)| w != o);
    assert!(differ.is_none_or(|t| t > 290), "the env transitions are paid otherwise from step {differ:?}");

    // Not a vacuous check: paid after the demonstrations without a fresh episode start, the
    // first transitions would have been paid otherwise.
    let mut used = occupancy_reward(&data);
    for episode in data.episodes().into_iter().filter(|e| data.is_expert[e.start]) {
        used.episode_start();
        for i in episode {
            used.reward(&widen(data.obs(i)), &widen(data.action(i)), &widen(data.next_obs(i)), 0.0);
        }
    }
    let stale: Vec<f64> = without[..20].iter().map(|(o, a, _)| used.reward(o, a, o, 0.0)).collect();
    let fresh: Vec<f64> = without[..20].iter().map(|p| p.2).collect();
    assert_ne!(stale, fresh, "the demonstrations use the gate's capacity up");
}

#[test]
fn a_run_with_demonstrations_stopped_anywhere_resumes_exactly() {
    let data = mixed_demonstrations();
    let config = SacConfig {
        total_steps: 1_200,
        learning_starts: 200,
        eval_every: 600,
        eval_episodes: 2,
        checkpoint_every: 400,
        ..small_config(0.25)
    };
    let whole = scratch("resume-whole");
    let mut reward = occupancy_reward(&data);
    let options = TrainOptions::default();
    let summary =
        train_with_demonstrations(TASK, &config, &mut reward, demos(&data), &whole, &options, &mut |_| {}).unwrap();
    assert!(summary.finished);

    // Killed at step 1000 (the last checkpoint is at 800), resumed with a fresh reward.
    let parted = scratch("resume-parted");
    let stopped = TrainOptions { resume: false, stop_at: Some(1_000) };
    let mut reward = occupancy_reward(&data);
    train_with_demonstrations(TASK, &config, &mut reward, demos(&data), &parted, &stopped, &mut |_| {}).unwrap();
    let state = read(&parted.join("checkpoints/step_0000000800/state.json"));
    assert!(state.contains("demonstration_rng"), "the demonstrations' stream is in the checkpoint");
    let resumed = TrainOptions { resume: true, stop_at: None };

    // A resume with other demonstrations, or none, is refused.
    let mut other = data.clone();
    let row = other.expert_indices()[3];
    other.actions[row * other.act_dim] += 0.25;
    let mut reward = occupancy_reward(&data);
    let err = train_with_demonstrations(TASK, &config, &mut reward, demos(&other), &parted, &resumed, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("pass the same demonstrations"), "{err}");
    let err = train(TASK, &config, &mut occupancy_reward(&data), &parted, &resumed, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("demonstration_share"), "{err}");
    let plain = SacConfig { demonstration_share: 0.0, ..config.clone() };
    let err = train(TASK, &plain, &mut occupancy_reward(&data), &parted, &resumed, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("configuration differs"), "{err}");

    let mut reward = occupancy_reward(&data);
    let summary2 =
        train_with_demonstrations(TASK, &config, &mut reward, demos(&data), &parted, &resumed, &mut |_| {}).unwrap();
    assert!(summary2.finished);
    assert_eq!(summary2.last_eval, summary.last_eval);
    assert_eq!(
        std::fs::read(whole.join("policy/policy.safetensors")).unwrap(),
        std::fs::read(parted.join("policy/policy.safetensors")).unwrap()
    );
    assert_eq!(read(&whole.join("episodes.csv")), read(&parted.join("episodes.csv")));
    assert_eq!(without_timing(&read(&whole.join("evals.csv")), 1), without_timing(&read(&parted.join("evals.csv")), 1));
    assert_eq!(without_timing(&read(&whole.join("train.csv")), 3), without_timing(&read(&parted.join("train.csv")), 3));
    std::fs::remove_dir_all(&whole).unwrap();
    std::fs::remove_dir_all(&parted).unwrap();
}

#[test]
fn bad_shares_and_unusable_demonstrations_are_refused_before_anything_is_written() {
    for (share, says) in [(1.0, "[0, 1)"), (-0.1, "[0, 1)"), (f64::NAN, "[0, 1)"), (0.01, "rounds to no row")] {
        let err = small_config(share).validate().unwrap_err().to_string();
        assert!(err.contains("demonstration_share") && err.contains(says), "{share}: {err}");
    }
    let err = SacConfig { batch_size: 4, ..small_config(0.9) }.validate().unwrap_err().to_string();
    assert!(err.contains("leaves no row for the replay buffer"), "{err}");

    let data = mixed_demonstrations();
    let out = scratch("refused");
    let mut reward = Recorder::default();
    let mut attempt = |demonstrations: Option<Demonstrations<'_>>| {
        let err = train_with_demonstrations(
            TASK,
            &small_config(0.25),
            &mut reward,
            demonstrations,
            &out,
            &TrainOptions::default(),
            &mut |_| {},
        )
        .unwrap_err()
        .to_string();
        assert!(!out.exists(), "a refused start writes nothing");
        err
    };
    let err = attempt(None);
    assert!(err.contains("demonstration_share") && err.contains("--demonstrations"), "{err}");
    // Another task's sizes.
    let mut ant = data.clone();
    ant.act_dim = 1;
    let err = attempt(Some(Demonstrations { data: &ant, name: "ant.hdf5" }));
    assert!(err.contains("ant.hdf5") && err.contains("Hopper-v4"), "{err}");
    // No expert transition.
    let mut none = data.clone();
    none.is_expert.iter_mut().for_each(|e| *e = false);
    let err = attempt(Some(Demonstrations { data: &none, name: "none.hdf5" }));
    assert!(err.contains("none.hdf5") && err.contains("expert"), "{err}");
    // A NaN in an expert transition (a NaN true reward is never read, so it does not matter).
    let mut nan = data.clone();
    let row = nan.expert_indices()[2];
    nan.next_observations[row * nan.obs_dim] = f32::NAN;
    nan.rewards[0] = f32::NAN;
    let err = attempt(Some(Demonstrations { data: &nan, name: "nan.hdf5" }));
    assert!(err.contains("nan.hdf5") && err.contains(&format!("transition {row}")), "{err}");
    assert!(reward.calls.is_empty(), "the reward is not called by a refused start");
}
