//! Arguments several commands share, flattened into each (`#[command(flatten)]`), so they are
//! spelt and documented once.

use clap::Args;

/// How a resumable training command (`sac`, `dac`, `valuedice`) is run: continued, stopped
/// early, shown.
#[derive(Args, Debug, Clone, Copy)]
pub struct RunControl {
    /// Continue the run in --out from its latest checkpoint (its configuration is reused;
    /// --steps may extend it).
    #[arg(long)]
    pub resume: bool,
    /// Stop after this step as if interrupted (resume later with --resume).
    #[arg(long)]
    pub stop_at: Option<u64>,
    /// No progress bar (logs still go to the files).
    #[arg(long)]
    pub quiet: bool,
}

/// A saved reward and a dataset of the same sizes (for `gate`, `shape`, `paid`); the error names
/// both files and their sizes.
pub fn reward_and_data(
    reward: &std::path::Path,
    data: &std::path::Path,
) -> anyhow::Result<(bicql_core::reward::RewardModel, bicql_core::dataset::Dataset)> {
    let model = bicql_core::reward::RewardModel::load(reward)?;
    let dataset = bicql_core::dataset::Dataset::read_hdf5(data)?;
    anyhow::ensure!(
        (dataset.obs_dim, dataset.act_dim) == (model.card.obs_dim, model.card.act_dim),
        "{}: the data has {} + {} dimensions, the reward {} takes {} + {}",
        data.display(),
        dataset.obs_dim,
        dataset.act_dim,
        reward.display(),
        model.card.obs_dim,
        model.card.act_dim
    );
    // Every number finite, and some transitions at all (a NaN would be paid as NaN, silently).
    dataset.check(data, None)?;
    Ok((model, dataset))
}

/// The description (`config.json`) of the run in `out` that `--resume` continues; a folder without
/// one holds no run, and the error says so and how to start one.
pub fn saved_run(out: &std::path::Path) -> anyhow::Result<(std::path::PathBuf, serde_json::Value)> {
    let path = out.join("config.json");
    anyhow::ensure!(
        path.is_file(),
        "{}: no run to resume here (it has no config.json); leave out --resume to start one",
        out.display()
    );
    let saved = bicql_core::store::read_json(&path)?;
    Ok((path, saved))
}
