//! A quick look at BiCQL-ML's dynamics on a generated dataset (demonstrator vs random):
//! `cargo run --release -p bicql-core --example irl_probe -- [outer] [q_steps] [reward_steps] [alpha]`
use bicql_core::bicql::{learn, BiCqlConfig, LearnOptions, TargetUpdate};
use bicql_core::dataset::{generate, Behaviour};
use bicql_core::policy::Policy;
use bicql_core::reward::RewardModel;
use bicql_core::stats::auc;
use bicql_envs::Task;
use rand::SeedableRng;

fn main() {
    let args: Vec<f64> = std::env::args().skip(1).map(|a| a.parse().unwrap()).collect();
    let get = |i: usize, d: f64| args.get(i).copied().unwrap_or(d);
    let task = Task::HalfCheetah;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let demonstrator = Policy::new(task.name(), task.observation_dim(), task.action_dim(), &[32], &mut rng).unwrap();
    let behaviours = [(Behaviour::Policy { name: "expert", policy: &demonstrator }, true), (Behaviour::Random, false)];
    let d = generate(task, &behaviours, 6, 3, "mixed").unwrap();
    let config = BiCqlConfig {
        outer_iterations: get(0, 8.0) as usize,
        q_steps: get(1, 300.0) as usize,
        reward_steps: get(2, 100.0) as usize,
        alpha: get(3, 1.0),
        batch_size: 128,
        hidden: vec![64, 64],
        target_update: TargetUpdate::Periodic { every: 100 },
        held_out_fraction: 0.1,
        probe_size: 256,
        seed: 1,
        ..BiCqlConfig::default()
    };
    let out = std::env::temp_dir().join(format!("irl-probe-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let expert: Vec<usize> = (0..d.len()).filter(|&i| d.is_expert[i]).collect();
    let random: Vec<usize> = (0..d.len()).filter(|&i| !d.is_expert[i]).collect();
    let summary = learn(&d, Some(task), &config, &out, &LearnOptions::default(), &mut |s| {
        println!(
            "it {:>2} ll {:>8.3} r_exp {:>7.3}±{:<6.3} r_oth {:>7.3}±{:<6.3} dr {:>7.4} gap {:>7.3} |Q| {:>7.3} be {:>7.4} V10 {:>7.3} V500 {:>7.3} rl {:.4} rho {:.3}",
            s.iteration, s.expert_log_likelihood, s.reward_mean_expert, s.reward_std_expert, s.reward_mean_other.unwrap_or(f64::NAN),
            s.reward_std_other.unwrap_or(f64::NAN), s.reward_change.unwrap_or(f64::NAN), s.cql_gap, s.q_scale, s.bellman_error, s.soft_value_m10, s.soft_value_m500, s.reward_loss.unwrap_or(f64::NAN), s.spearman_true_reward.unwrap_or(f64::NAN)
        );
    })
    .unwrap();
    let mut model = RewardModel::load(summary.reward_dir.as_ref().unwrap()).unwrap();
    let score = |rows: &[usize], m: &mut RewardModel| {
        m.evaluate(&d.state_actions(rows)).iter().map(|&v| v as f64).collect::<Vec<f64>>()
    };
    println!("AUC expert vs random: {:.3}", auc(&score(&expert, &mut model), &score(&random, &mut model)));
    let _ = std::fs::remove_dir_all(&out);
}
