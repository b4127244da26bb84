//! `bicql bench ...`: speed measurements, each printed as a table or one JSON object.

use bicql_core::bench::{bench_dac, bench_gate, bench_irl, bench_peers, bench_sac, SacBench, SacBenchReport};
use bicql_core::nn::bench::{run as bench_nn, NnBenchConfig};
use bicql_envs::bench::{bench_envs, EnvBenchConfig, TaskBench};
use bicql_envs::Task;
use clap::{Args, Subcommand};
use std::process::ExitCode;

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Env steps/s of each task against a bare loop of frame_skip mj_step calls on the same
    /// model, with the same actions and resets, in the same run; and N envs in parallel.
    Env {
        /// Tasks to measure (default: all four).
        #[arg(long = "task")]
        tasks: Vec<Task>,
        /// Env steps per timed run.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Timed runs of each kind; the best is kept.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Batch sizes of envs stepped in parallel on the thread pool.
        #[arg(long = "parallel-envs", value_delimiter = ',', default_values_t = [2, 8])]
        parallel_envs: Vec<usize>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// SAC updates/s for each task's dimensions (batch 256, 256×256 nets) on 1 thread, on all
    /// threads, and as independent 1-thread runs side by side; GFLOP/s and the fraction of the
    /// GEMM peak measured in the same run.
    Sac(UpdateBenchArgs),
    /// DAC's training step (a discriminator step on 256 demonstrations and 256 replay
    /// transitions with its gradient penalty, the SAC batch relabelled, the SAC update) per
    /// second, in the settings of `bench sac`.
    Dac(UpdateBenchArgs),
    /// The gated preset's reward in SAC's collection: occupancy-gate (and nearest-neighbour
    /// gate) evaluations per second against env steps per second in the same run, and the
    /// gate's share of a collection step.
    Gate {
        /// Tasks to measure (default: all four).
        #[arg(long = "task")]
        tasks: Vec<Task>,
        /// Demonstration points (10 trajectories: 10,000).
        #[arg(long, default_value_t = 10_000)]
        demonstrations: usize,
        /// Steps per timed window.
        #[arg(long, default_value_t = 2_000)]
        steps: usize,
        /// Timed windows; the best is kept.
        #[arg(long, default_value_t = 3)]
        windows: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// BiCQL-ML's critic step (Q on the batch and on M = 10 uniform actions per state, target
    /// on s') and reward step, per second, GFLOP/s and fraction of the GEMM peak measured in
    /// the same run, on 1 thread and on all threads.
    Irl {
        /// Tasks to measure (default: all four).
        #[arg(long = "task")]
        tasks: Vec<Task>,
        /// Steps per timed window.
        #[arg(long, default_value_t = 100)]
        steps: usize,
        /// Timed windows; their median and range are reported.
        #[arg(long, default_value_t = 7)]
        windows: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// The reward learners beside BiCQL-ML: offline IQ-Learn's training step (critic, then
    /// actor) and CSIL's, per second, GFLOP/s and fraction of the GEMM peak measured in the same
    /// run, on 1 thread and on all threads.
    Peers {
        /// Tasks to measure (default: all four).
        #[arg(long = "task")]
        tasks: Vec<Task>,
        /// Steps per timed window.
        #[arg(long, default_value_t = 100)]
        steps: usize,
        /// Timed windows; the best is kept.
        #[arg(long, default_value_t = 3)]
        windows: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// The neural-network primitives: the machine's f32 GEMM peak measured in this run, and an
    /// MLP training step (HalfCheetah critic dims, batch 256 and 2560) as a fraction of it,
    /// for each thread count.
    Nn {
        /// Thread counts to measure (default: 1 and all cores).
        #[arg(long = "threads-list", value_delimiter = ',')]
        threads: Vec<usize>,
        /// Repetitions of each timed step.
        #[arg(long, default_value_t = 300)]
        repeats: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

/// The options of `bench sac` and `bench dac`.
#[derive(Args)]
struct UpdateBenchArgs {
    /// Tasks to measure (default: all four).
    #[arg(long = "task")]
    tasks: Vec<Task>,
    /// Training steps (updates) per timed window.
    #[arg(long, default_value_t = 200)]
    updates: usize,
    /// Timed windows; their median and range are reported.
    #[arg(long, default_value_t = 7)]
    windows: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: BenchArgs) -> anyhow::Result<ExitCode> {
    match args.what {
        BenchWhat::Env { tasks, steps, repeats, parallel_envs, json } => {
            anyhow::ensure!(steps > 0 && repeats > 0, "--steps and --repeats must be at least 1");
            anyhow::ensure!(parallel_envs.iter().all(|&n| n > 0), "--parallel-envs sizes must be at least 1");
            let tasks = if tasks.is_empty() { Task::ALL.to_vec() } else { tasks };
            let config = EnvBenchConfig { steps, repeats, parallel_envs };
            if !json {
                println!(
                    "{:<15} {:>14} {:>14} {:>13} {:>7}  parallel ({} threads)",
                    "task",
                    "env steps/s",
                    "bare steps/s",
                    "mj_step/s",
                    "ratio",
                    rayon::current_num_threads()
                );
            }
            let report = bench_envs(&tasks, &config, |t| {
                if json {
                    eprintln!("measured {}", t.task);
                } else {
                    print_row(t);
                }
            })?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Sac(args) => update_bench(args, false),
        BenchWhat::Dac(args) => update_bench(args, true),
        BenchWhat::Gate { tasks, demonstrations, steps, windows, json } => {
            anyhow::ensure!(steps > 0 && windows > 0, "--steps and --windows must be at least 1");
            anyhow::ensure!(demonstrations >= 2, "--demonstrations must be at least 2");
            let tasks = if tasks.is_empty() { Task::ALL.to_vec() } else { tasks };
            if !json {
                println!(
                    "{:<15} {:>7} {:>8} {:>11} {:>14} {:>13} {:>17}",
                    "task", "points", "features", "env steps/s", "occupancy/s", "nearest/s", "gate's share"
                );
            }
            let rows = bench_gate(&tasks, demonstrations, steps, windows, |r| {
                if !json {
                    println!(
                        "{:<15} {:>7} {:>8} {:>11.0} {:>14.0} {:>13.0} {:>16.0}%",
                        r.task,
                        r.demonstrations,
                        r.features,
                        r.env_steps_per_s,
                        r.occupancy_gates_per_s,
                        r.nearest_gates_per_s,
                        100.0 * r.occupancy_share_of_collection
                    );
                }
            })?;
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "results": rows }))?);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Irl { tasks, steps, windows, json } => {
            anyhow::ensure!(steps > 0 && windows > 0, "--steps and --windows must be at least 1");
            let tasks = if tasks.is_empty() { Task::ALL.to_vec() } else { tasks };
            if !json {
                println!(
                    "{:<15} {:>7} {:>9} {:>9} {:>8} {:>11} {:>11} {:>9} {:>8} {:>11}",
                    "task",
                    "threads",
                    "Q steps/s",
                    "GFLOP/s",
                    "of peak",
                    "(range)",
                    "r steps/s",
                    "GFLOP/s",
                    "of peak",
                    "(range)"
                );
                println!("(medians over {windows} windows; the range is the slowest and the fastest window)");
            }
            let rows = bench_irl(&tasks, steps, windows, |r| {
                if json {
                    eprintln!("measured {} on {} thread(s)", r.task, r.threads);
                } else {
                    println!(
                        "{:<15} {:>7} {:>9.1} {:>9.1} {:>7.0}% {:>11} {:>11.1} {:>9.1} {:>7.0}% {:>11}",
                        r.task,
                        r.threads,
                        r.q_steps_per_s,
                        r.q_step_gflops,
                        100.0 * r.q_step_fraction_of_peak,
                        percent_range(r.q_step_fraction_of_peak_range),
                        r.reward_steps_per_s,
                        r.reward_step_gflops,
                        100.0 * r.reward_step_fraction_of_peak,
                        percent_range(r.reward_step_fraction_of_peak_range)
                    );
                }
            });
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "results": rows }))?);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Peers { tasks, steps, windows, json } => {
            anyhow::ensure!(steps > 0 && windows > 0, "--steps and --windows must be at least 1");
            let tasks = if tasks.is_empty() { Task::ALL.to_vec() } else { tasks };
            if !json {
                println!(
                    "{:<9} {:<15} {:>7} {:>9} {:>9} {:>8}",
                    "learner", "task", "threads", "steps/s", "GFLOP/s", "of peak"
                );
            }
            let rows = bench_peers(&tasks, steps, windows, |r| {
                if json {
                    eprintln!("measured {} on {} with {} thread(s)", r.learner, r.task, r.threads);
                } else {
                    println!(
                        "{:<9} {:<15} {:>7} {:>9.1} {:>9.1} {:>7.0}%",
                        r.learner,
                        r.task,
                        r.threads,
                        r.steps_per_s,
                        r.gflops,
                        100.0 * r.fraction_of_peak
                    );
                }
            });
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "results": rows }))?);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Nn { threads, repeats, json } => {
            anyhow::ensure!(repeats > 0 && threads.iter().all(|&t| t > 0), "--repeats and thread counts must be ≥ 1");
            let mut config = NnBenchConfig { step_repetitions: repeats, ..NnBenchConfig::default() };
            if !threads.is_empty() {
                config.threads = threads;
            }
            let report = bench_nn(&config);
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{report}");
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `[0.61, 0.74]` as `61–74 %`.
fn percent_range([low, high]: [f64; 2]) -> String {
    format!("{:.0}–{:.0}%", 100.0 * low, 100.0 * high)
}

/// `bench sac` and `bench dac`: one table (or JSON object) of training steps per second.
fn update_bench(args: UpdateBenchArgs, dac: bool) -> anyhow::Result<ExitCode> {
    let UpdateBenchArgs { tasks, updates, windows, json } = args;
    anyhow::ensure!(updates > 0 && windows > 0, "--updates and --windows must be at least 1");
    let tasks = if tasks.is_empty() { Task::ALL.to_vec() } else { tasks };
    if !json {
        println!(
            "{:<15} {:<28} {:>10} {:>9} {:>9} {:>8} {:>11}",
            "task", "setting", "updates/s", "GFLOP/s", "peak", "of peak", "(range)"
        );
        println!("(medians over {windows} windows; the range is the slowest and the fastest window)");
    }
    let show = |r: &SacBench| {
        if json {
            eprintln!("measured {} ({})", r.task, r.setting);
        } else {
            println!(
                "{:<15} {:<28} {:>10.1} {:>9.1} {:>9.1} {:>7.0}% {:>11}",
                r.task,
                r.setting,
                r.updates_per_s,
                r.gflops,
                r.peak_gflops,
                100.0 * r.fraction_of_peak,
                percent_range(r.fraction_of_peak_range)
            );
        }
    };
    let report: SacBenchReport =
        if dac { bench_dac(&tasks, updates, windows, show) } else { bench_sac(&tasks, updates, windows, show) };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_row(t: &TaskBench) {
    let parallel: Vec<String> =
        t.parallel.iter().map(|p| format!("{} envs {:.0}/s", p.envs, p.env_steps_per_s)).collect();
    println!(
        "{:<15} {:>14.0} {:>14.0} {:>13.0} {:>7.3}  {}",
        t.task,
        t.env_steps_per_s,
        t.bare_steps_per_s,
        t.mj_step_per_s,
        t.ratio,
        parallel.join(", ")
    );
}
