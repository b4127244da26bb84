//! Potential-based shaping in SAC (bicql_core::shaping): every transition SAC stores — its own and
//! the demonstration rows — is paid the reward plus γΦ(s') − Φ(s), with Φ = 0 after a terminal step.

use bicql_core::dataset::{generate, Behaviour, Dataset};
use bicql_core::nn::{Activation, Init, Mlp};
use bicql_core::policy::Policy;
use bicql_core::replay_buffer::Batch;
use bicql_core::reward::{RewardModel, RewardScaling, RewardSource};
use bicql_core::sac::{train_with_demonstrations, Demonstrations, SacConfig, TrainOptions};
use bicql_envs::Task;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const TASK: Task = Task::Hopper;

fn demonstrations() -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let policy = Policy::new(TASK.name(), TASK.observation_dim(), TASK.action_dim(), &[16], &mut rng).unwrap();
    let behaviours = [(Behaviour::Random, false), (Behaviour::Policy { name: "expert", policy: &policy }, true)];
    generate(TASK, &behaviours, 3, 4, "mixed").unwrap()
}

fn shaped_reward(data: &Dataset, scale: f64) -> RewardModel {
    let (o, a) = (data.obs_dim, data.act_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let net = Mlp::new(&[o + a, 16, 1], Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng).unwrap();
    let shaping = RewardModel::demonstration_shaping(data, scale, 3.0).unwrap();
    assert!(shaping.is_some());
    RewardModel::fitted(net, Some(TASK.name()), serde_json::json!({}), data)
        .scaled(RewardScaling::NonNegative)
        .with_shaping(shaping)
}

/// The reward, keeping every batch SAC trains on (as stored: a fixed reward relabels nothing).
struct Batches {
    inner: RewardModel,
    batches: Vec<Batch>,
}

impl RewardSource for Batches {
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn reward(&mut self, obs: &[f64], action: &[f64], next_obs: &[f64], env_reward: f64) -> f64 {
        self.inner.reward(obs, action, next_obs, env_reward)
    }
    fn shaping(&mut self, obs: &[f64], next_obs: &[f64], terminated: bool, discount: f64) -> f64 {
        self.inner.shaping(obs, next_obs, terminated, discount)
    }
    fn relabel(&mut self, batch: &mut Batch) {
        self.batches.push(batch.clone());
    }
}

#[test]
fn sac_stores_the_reward_plus_the_shaping_of_every_transition() {
    let data = demonstrations();
    let gamma = 0.97;
    let config = SacConfig {
        total_steps: 400,
        learning_starts: 300,
        buffer_size: 5_000,
        batch_size: 64,
        hidden: vec![16, 16],
        eval_every: 0,
        checkpoint_every: 0,
        log_every: 100,
        seed: 5,
        gamma,
        demonstration_share: 0.25,
        ..SacConfig::default()
    };
    let out = std::env::temp_dir().join(format!("bicql-shaping-sac-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut reward = Batches { inner: shaped_reward(&data, 20.0), batches: Vec::new() };
    let demos = Some(Demonstrations { data: &data, name: "test.hdf5" });
    train_with_demonstrations(TASK, &config, &mut reward, demos, &out, &TrainOptions::default(), &mut |_| {}).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
    assert_eq!(reward.batches.len(), 100);

    let mut fresh = shaped_reward(&data, 20.0);
    let mut unshaped = fresh.clone().with_shaping(None);
    let (mut terminal, mut moved) = (0, 0);
    for batch in &reward.batches {
        for j in 0..batch.rewards.ncols() {
            let widen = |m: &nalgebra::DMatrix<f32>| m.column(j).iter().map(|&x| x as f64).collect::<Vec<f64>>();
            let (s, a, s2) = (widen(&batch.obs), widen(&batch.actions), widen(&batch.next_obs));
            let end = batch.terminals[j] == 1.0;
            let r = fresh.reward(&s, &a, &s2, 0.0);
            let f = fresh.shaping(&s, &s2, end, gamma);
            assert_eq!(batch.rewards[j], (r + f) as f32, "column {j}: stored {} vs {r} + {f}", batch.rewards[j]);
            assert_eq!(unshaped.reward(&s, &a, &s2, 0.0), r, "the shaping is beside the reward, not in it");
            if end {
                let mut phi = fresh.shaping.clone().unwrap();
                assert_eq!(f, -phi.potential(&s), "a terminal step gives Φ(s) back");
                terminal += 1;
            }
            moved += (f.abs() > 1e-3) as usize;
        }
    }
    assert!(terminal > 0, "some sampled transitions end in a fall");
    assert!(moved > 1000, "the shaping is not vacuous: {moved} columns move it");
}
