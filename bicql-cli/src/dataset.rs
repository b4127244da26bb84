//! `bicql dataset`: generate a dataset (D4RL's HDF5 layout) from the shipped policies.

use bicql_core::dataset::{generate, DatasetKind};
use bicql_core::policy::Policy;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct DatasetArgs {
    /// The task: halfcheetah, hopper, walker2d or ant.
    #[arg(long, default_value = "hopper")]
    task: Task,
    /// `expert`: expert episodes only (D = D_E); `mixed`: random, medium and expert episodes,
    /// the expert ones marked as D_E; `scripted`: the expert episodes of `expert` (the same rows)
    /// and, as non-expert data made without any policy or reward, the audit's scripted sets
    /// (uniform random actions, the zero action, a PD hold of the initial pose).
    #[arg(long, default_value = "expert")]
    kind: DatasetKind,
    /// Episodes (of each behaviour, for `mixed` and `scripted`).
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the episodes' resets and action noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output HDF5 file.
    #[arg(long)]
    out: PathBuf,
    /// Folder with expert/ and medium/ policies (default: the shipped assets/policies/<task>).
    #[arg(long)]
    policies: Option<PathBuf>,
}

pub fn run(args: DatasetArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    // Refused before the episodes are generated: a folder, a device, a FIFO at --out.
    bicql_core::store::atomic_target(&args.out)?;
    let dir = match &args.policies {
        Some(dir) => dir.clone(),
        None => bicql_core::assets::policies_dir(args.task)?,
    };
    let expert = Policy::load_for(&dir.join("expert"), args.task)?;
    let medium = match args.kind {
        DatasetKind::Mixed => Some(Policy::load_for(&dir.join("medium"), args.task)?),
        DatasetKind::Expert | DatasetKind::Scripted => None,
    };
    let behaviours = args.kind.behaviours(&expert, medium.as_ref()).map_err(anyhow::Error::msg)?;
    let kind = match args.kind {
        DatasetKind::Expert => "expert",
        DatasetKind::Mixed => "mixed",
        DatasetKind::Scripted => "scripted",
    };
    let mut data = generate(args.task, &behaviours, args.episodes, args.seed, kind)?;
    // The shipped policies are named as the repository holds them, not by the cache folder.
    let policies = match &args.policies {
        Some(dir) => dir.display().to_string(),
        None => format!("assets/policies/{}", args.task.name()),
    };
    data.metadata.source =
        serde_json::json!({"policies": policies, "command": std::env::args().collect::<Vec<_>>().join(" ")});
    data.write_hdf5(&args.out)?;
    println!(
        "{} {kind} dataset: {} transitions, {} of them expert, in {}",
        args.task.gym_id(),
        data.len(),
        data.expert_indices().len(),
        args.out.display()
    );
    // The rows' episodes are the metadata's, in order; one that ends in a terminal transition fell
    // (or otherwise left the healthy range) before the time limit.
    let ended_by_termination: Vec<bool> = data.episodes().iter().map(|rows| data.terminals[rows.end - 1]).collect();
    for who in ["random", "medium", "zero-action", "hold-initial-pose", "expert"] {
        let episodes: Vec<(f64, bool)> = data
            .metadata
            .episodes
            .iter()
            .zip(&ended_by_termination)
            .filter(|(e, _)| e.policy == who)
            .map(|(e, &terminated)| (e.episode_return, terminated))
            .collect();
        if !episodes.is_empty() {
            let mean = episodes.iter().map(|e| e.0).sum::<f64>() / episodes.len() as f64;
            let terminated = episodes.iter().filter(|e| e.1).count();
            println!(
                "  {who:<17} {} episodes, mean true return {mean:.1}, {terminated} ended by termination (a fall) before the time limit",
                episodes.len()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
