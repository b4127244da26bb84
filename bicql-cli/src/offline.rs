//! What the commands of the offline learners (`bc`, `valuedice`, `iqlearn`, `csil`) share: the dataset with its
//! task, their configuration, and the score of a return against the shipped expert and random policy.

use bicql_core::dataset::Dataset;
use bicql_core::eval::normalized_score;
use bicql_core::experts::load_returns;
use bicql_envs::Task;
use std::path::Path;

/// Reads and checks the dataset at `path` for `task` (default: the task its metadata names).
pub fn dataset_and_task(path: &Path, task: Option<Task>) -> anyhow::Result<(Dataset, Task)> {
    let data = Dataset::read_hdf5(path)?;
    let task = match task.or_else(|| data.metadata.task.as_deref().and_then(|t| t.parse().ok())) {
        Some(t) => t,
        None => anyhow::bail!("{}: the dataset names no task; pass --task", path.display()),
    };
    data.check(path, Some(task))?;
    Ok((data, task))
}

/// Prints the normalised score of `mean_return` when `task` has shipped policies to score against.
pub fn print_normalised_score(task: Task, mean_return: f64) {
    if let Some(returns) = bicql_core::assets::policies_dir(task).ok().and_then(|d| load_returns(&d).ok()) {
        let score = normalized_score(mean_return, returns.random.mean_return, returns.expert.mean_return);
        println!(
            "normalised score {score:.1} (shipped expert {:.1}, random {:.1})",
            returns.expert.mean_return, returns.random.mean_return
        );
    }
}

/// The configuration of an offline learner's run in `out`: with `resume`, the run's own
/// (`config.json`, which `--config` may not change and `--seed` may only repeat, so the command
/// that started a run resumes it when given again with `--resume`); else `--config`'s fields over
/// the defaults.
pub fn config_of<C: serde::de::DeserializeOwned + Default>(
    out: &Path,
    resume: bool,
    config: Option<&Path>,
    seed: Option<u64>,
) -> anyhow::Result<C> {
    if resume {
        let (path, saved) = crate::args::saved_run(out)?;
        let own_seed = saved["config"]["seed"].as_u64();
        anyhow::ensure!(
            config.is_none() && seed.is_none_or(|s| Some(s) == own_seed),
            "--resume continues the run's own configuration ({}); only --steps may change it",
            path.display()
        );
        return serde_json::from_value(saved["config"].clone())
            .map_err(|e| anyhow::anyhow!("{}: field `config`: {e}", path.display()));
    }
    Ok(match config {
        Some(path) => bicql_core::store::read_config::<C>(path)?,
        None => C::default(),
    })
}
