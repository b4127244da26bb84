//! bicql as a library, the way another robotics crate would call it: generate expert
//! demonstrations from the shipped Hopper expert, learn a reward from them with BiCQL-ML (the
//! gated preset), audit it, and train SAC on it, measuring the true return.
//!
//!     cargo run --release -p from-demonstrations -- OUT [--smoke]
//!
//! Without `--smoke` every stage runs at bicql's default budget (about 40 minutes of one core);
//! `--smoke` shrinks every stage to seconds (what the tests run). Only the public API of
//! bicql-core and bicql-envs is used.

use bicql_core::audit::{audit, shipped_bank, AuditOptions};
use bicql_core::bicql::{learn, BiCqlConfig, LearnOptions, Preset};
use bicql_core::budget::Budget;
use bicql_core::dataset::{generate, Behaviour};
use bicql_core::policy::Policy;
use bicql_core::reward::{RewardModel, RewardScaling};
use bicql_core::sac::{train, SacConfig, TrainOptions};
use bicql_envs::Task;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().ok_or("usage: from-demonstrations OUT [--smoke]")?);
    let smoke = args.next().as_deref() == Some("--smoke");
    let task = Task::Hopper;

    // 1. Demonstrations: two episodes of the shipped expert, sampled as D4RL does.
    let expert = Policy::load(&bicql_core::assets::policies_dir(task)?.join("expert"))?;
    let data = generate(task, &[(Behaviour::Policy { name: "expert", policy: &expert }, true)], 2, 0, "expert")?;
    println!("demonstrations: {} transitions", data.len());

    // 2. The reward, learned offline from them alone.
    let mut irl = Preset::Gated.apply(Some(task), BiCqlConfig::for_budget(Budget::Default));
    if smoke {
        irl = BiCqlConfig {
            outer_iterations: 2,
            q_steps: 50,
            reward_steps: 20,
            hidden: vec![32, 32],
            batch_size: 64,
            ..irl
        };
    }
    let learned = learn(&data, Some(task), &irl, &out.join("irl"), &LearnOptions::default(), &mut |_| {})?;
    let reward_dir = learned.reward_dir.ok_or("the reward learner did not finish")?;
    let mut reward = RewardModel::load_for(&reward_dir, task)?.scaled(RewardScaling::NonNegative);

    // 3. Before an agent is trained on it: does it pay the expert more than other behaviours?
    let bank = shipped_bank(task, true, Vec::new())?;
    let report =
        audit(task, &reward, &bank, &AuditOptions { episodes: if smoke { 1 } else { 5 }, ..Default::default() })?;
    println!(
        "audit: expert paid most: {} (smallest margin {:.2}, {})",
        report.expert_paid_most, report.min_margin, report.worst_set
    );

    // 4. SAC on the learned reward, measured by the true return it never sees.
    let mut sac = SacConfig::for_budget(Budget::Default, task);
    if smoke {
        sac = SacConfig {
            total_steps: 2_000,
            learning_starts: 500,
            batch_size: 64,
            hidden: vec![32, 32],
            eval_every: 1_000,
            eval_episodes: 2,
            checkpoint_every: 1_000,
            ..sac
        };
    }
    let summary = train(task, &sac, &mut reward, &out.join("sac"), &TrainOptions::default(), &mut |_| {})?;
    let (step, mean, std) = summary.last_eval.ok_or("SAC made no evaluation")?;
    println!("SAC on the learned reward: true return {mean:.1} ± {std:.1} after {step} env steps");
    Ok(())
}
