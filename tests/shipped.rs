//! The shipped policies (`assets/policies/<task>/`) are what their `returns.json` says:
//! re-evaluating them on the same seeds gives the same numbers, to the last bit.

use bicql_core::eval::evaluate_summary;
use bicql_core::experts::load_returns;
use bicql_core::policy::Policy;
use bicql_envs::Task;
use std::path::PathBuf;

#[test]
fn shipped_policies_reproduce_their_returns() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/policies");
    let mut checked = 0;
    for task in Task::ALL {
        let dir = root.join(task.name());
        let Ok(returns) = load_returns(&dir) else { continue };
        assert_eq!(returns.task, task.gym_id());
        for shipped in [&returns.expert, &returns.medium] {
            let policy = Policy::load(&dir.join(&shipped.path)).unwrap();
            assert_eq!((policy.card.obs_dim, policy.card.act_dim), (task.observation_dim(), task.action_dim()));
            let again = evaluate_summary(&policy, task, shipped.episodes, shipped.first_seed).unwrap();
            assert_eq!(again.mean_return, shipped.mean_return, "{task} {}", shipped.path);
            assert_eq!(again.std_return, shipped.std_return, "{task} {}", shipped.path);
            println!(
                "{task} {}: {:.1} ± {:.1} over {} episodes, as shipped",
                shipped.path, again.mean_return, again.std_return, again.episodes
            );
        }
        assert!(
            returns.expert.mean_return > returns.medium.mean_return
                && returns.medium.mean_return > returns.random.mean_return
        );
        checked += 1;
    }
    assert!(checked >= 1, "no shipped policy found under {}", root.display());
}
