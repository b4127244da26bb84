//! `bicql audit`: does a learned reward pay the expert more than a bank of other behaviours?

use bicql_core::audit::{audit, render_set, shipped_bank, table, top_set, AuditOptions, AUDIT_SEED_BASE};
use bicql_core::render::{write_gif, ClipConfig};
use bicql_core::reward::{LowestReward, RewardModel, RewardScaling};
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct AuditArgs {
    /// A reward folder (`bicql irl`'s reward/, or any rewards/iteration_NNN/); given several
    /// times, the lowest of them per step (as `bicql sac`).
    #[arg(long, required = true)]
    reward: Vec<PathBuf>,
    /// The task (default: the one in the reward's card).
    #[arg(long)]
    task: Option<Task>,
    /// How the reward is scaled: the agent's convention (as `bicql sac --reward-scaling`).
    #[arg(long, default_value_t = RewardScaling::NonNegative)]
    reward_scaling: RewardScaling,
    /// Episodes per set of the bank.
    #[arg(long, default_value_t = 5)]
    episodes: usize,
    /// Seed of the first episode of each set (episode i uses seed + i).
    #[arg(long, default_value_t = AUDIT_SEED_BASE)]
    seed: u64,
    /// More policies for the bank, as NAME=DIR (e.g. bc=RUN/bc/policy), acting deterministically.
    #[arg(long = "policy", value_name = "NAME=DIR")]
    policies: Vec<String>,
    /// Leave the kept exploit policies (assets/audit/<task>) out of the bank.
    #[arg(long)]
    no_kept: bool,
    /// Exit with status 3 unless every set is paid at least this margin below the expert
    /// (pooled standard deviations of learned return; bare flag: 0, i.e. strictly less).
    #[arg(long, num_args = 0..=1, default_missing_value = "0", value_name = "MARGIN")]
    require_margin: Option<f64>,
    /// Also write a clip (animated GIF) of the set the reward pays most for: its first episode,
    /// with the true and the learned return drawn (e.g. to see what an exploit looks like).
    #[arg(long, value_name = "FILE.gif")]
    render_top: Option<PathBuf>,
    /// Also the scripted check against these demonstrations (an HDF5 dataset of the task): what
    /// the reward pays the demonstrations as recorded against each reward-free scripted behaviour
    /// (random, zero action, initial-pose hold, full torque) — the part of the audit that needs no
    /// expert policy. With --json, under `scripted_check`.
    #[arg(long, value_name = "FILE.hdf5")]
    demonstrations: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: AuditArgs) -> anyhow::Result<ExitCode> {
    let first = RewardModel::load(&args.reward[0])?;
    let task = match (args.task, first.card.task.as_deref()) {
        (Some(t), _) => t,
        (None, Some(name)) => name.parse().map_err(|e| anyhow::anyhow!("{}: {e}", args.reward[0].display()))?,
        (None, None) => anyhow::bail!("{}: the reward's card names no task; pass --task", args.reward[0].display()),
    };
    let mut models = Vec::new();
    for dir in &args.reward {
        models.push(RewardModel::load_for(dir, task)?.scaled(args.reward_scaling));
    }
    if models.iter().any(|m| m.shaping.is_some()) {
        // The shaping is paid beside the reward while an agent trains; it moves every policy's
        // discounted return by the same −E Φ(s₀), so it cannot change how the bank is ranked.
        eprintln!("bicql audit: the reward's potential shaping is left out (it changes no policy's rank)");
    }
    let reward = LowestReward::new(models).expect("models of the task's sizes");
    let mut extra = Vec::new();
    for spec in &args.policies {
        let (name, dir) = spec
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--policy {spec:?}: expected NAME=DIR, e.g. bc=runs/hopper/bc/policy"))?;
        extra.push((name.to_string(), PathBuf::from(dir)));
    }
    if let Some(out) = &args.render_top {
        let is_gif = out.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif"));
        anyhow::ensure!(is_gif, "--render-top {}: the clip is an animated GIF; name the file *.gif", out.display());
    }
    let demonstrations = match &args.demonstrations {
        Some(path) => {
            let data = bicql_core::dataset::Dataset::read_hdf5(path)?;
            data.check(path, Some(task))?;
            Some(data)
        }
        None => None,
    };
    let bank = shipped_bank(task, !args.no_kept, extra)?;
    let options = AuditOptions { episodes: args.episodes, seed: args.seed };
    let report = audit(task, &reward, &bank, &options)?;
    let scripted = match &demonstrations {
        Some(data) => Some(bicql_core::audit::scripted_check(task, &reward, data, &options)?),
        None => None,
    };
    if let Some(out) = &args.render_top {
        let top = top_set(&report).expect("a bank has sets");
        let config = ClipConfig { steps: 300, every: 2, ..ClipConfig::default() };
        let clip = render_set(task, &reward, &bank, &top.name, &options, &config)?;
        write_gif(&clip, out)?;
        eprintln!(
            "{}: the set paid most, {} (learned return {:.1} per episode), its first episode",
            out.display(),
            top.name,
            top.learned_return
        );
    }
    if args.json {
        let mut value = serde_json::to_value(&report)?;
        if let Some(check) = &scripted {
            value["scripted_check"] = serde_json::to_value(check)?;
        }
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print!("{}", table(&report));
        if let Some(check) = &scripted {
            print!("{}", bicql_core::audit::scripted_table(check));
        }
    }
    match args.require_margin {
        Some(m) if report.min_margin.is_nan() || report.min_margin <= m => {
            eprintln!(
                "bicql audit: the expert's margin over {} is {:.2}, not above the required {m}",
                report.worst_set, report.min_margin
            );
            Ok(ExitCode::from(3))
        }
        _ => Ok(ExitCode::SUCCESS),
    }
}
