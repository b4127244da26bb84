//! The paper's figures and table from a finished [`sweep`](crate::sweep) (what `bicql
//! reproduce` writes after its sweep): per data regime (1 and 10 expert trajectories) one figure
//! with a panel per task — every method's true return against env steps, the mean over seeds
//! with a band of ± one standard deviation over seeds (the sample std, n − 1), BC's and
//! ValueDICE's final returns (offline: no env steps) and the expert's and the random policy's as
//! levels — as SVG and PNG; a CSV of every seed's curve; a markdown table of final normalised
//! scores, env steps to 90 % of the expert and env steps used.
//!
//! The figures are drawn with `plotters` (one drawing, two backends). Its PNG text needs a font:
//! plotters' default `ttf` feature would link the system's fontconfig and freetype and read its
//! fonts, so instead the text is drawn by its pure-Rust `ab_glyph` feature with DejaVu Sans
//! embedded in the binary (the `dejavu` crate): the same figure on any machine.
//!
//! ```no_run
//! use bicql_core::{reproduce, sweep::SweepDir};
//! let runs = reproduce::collect(&SweepDir::new(std::path::Path::new("runs/paper")))?;
//! let written = reproduce::write_all(&runs, std::path::Path::new("runs/paper/figures"))?;
//! println!("{}", written.table);
//! # Ok::<(), bicql_core::reproduce::ReproduceError>(())
//! ```

use crate::eval::{normalized_score, steps_to_reach};
use crate::pipeline::{parse_eval_curve, RunResult};
use crate::stats::{mean_sd_sample, mean_sd_text};
use crate::store::{self, StoreError};
use crate::sweep::{SweepDir, SweepError};
use crate::timing::Timings;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why the figures or the table could not be made.
#[derive(Debug, Error)]
pub enum ReproduceError {
    /// The sweep folder could not be read.
    #[error(transparent)]
    Sweep(#[from] SweepError),
    /// A file could not be written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The sweep has no finished job yet.
    #[error("no job of the sweep in {0} has finished (no jobs/*/result.json): nothing to draw")]
    Empty(PathBuf),
    /// plotters could not draw a figure.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The figure's file.
        path: PathBuf,
        /// plotters' error.
        message: String,
    },
}

/// One method's run on one seed of one cell.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedRun {
    /// The method: `BiCQL-ML (gated)`, `BiCQL-ML (paper)`, `DAC`, `BC`, `ValueDICE`, `SAC on
    /// IQ-Learn's reward`, `IQ-Learn (offline policy)`, `SAC on CSIL's reward`, `SAC on the true reward`.
    pub method: String,
    /// The task's command-line name.
    pub task: String,
    /// Expert trajectories.
    pub trajectories: usize,
    /// The seed.
    pub seed: u64,
    /// `(env step, mean true return)` of its evaluations; empty for the offline methods.
    pub curve: Vec<(u64, f64)>,
    /// The last evaluation's mean true return.
    pub final_return: f64,
    /// Env steps it used (0: offline).
    pub env_steps: u64,
    /// The shipped expert's return (the 100 of the normalised score).
    pub expert_return: f64,
    /// The uniform random policy's return (its 0).
    pub random_return: f64,
    /// Core-hours of the stages that made it, from the job's `timings.json` (none in runs from
    /// before the file): BiCQL-ML's demonstrations, reward, SAC, audit and report; each
    /// baseline's own stage; an other reward learner's offline stage and its SAC.
    pub core_hours: Option<f64>,
}

impl SeedRun {
    /// 100·(R − R_random)/(R_expert − R_random) of the final return.
    pub fn normalised(&self) -> f64 {
        normalized_score(self.final_return, self.random_return, self.expert_return)
    }
    /// The first evaluation at 90 % of the expert on the normalised scale (None: never, or offline).
    pub fn steps_to_90(&self) -> Option<u64> {
        steps_to_reach(&self.curve, self.random_return + 0.9 * (self.expert_return - self.random_return))
    }
}

/// Every method's seed runs of the finished jobs of the sweep in `dir`.
pub fn collect(dir: &SweepDir) -> Result<Vec<SeedRun>, ReproduceError> {
    let spec = dir.read_spec()?;
    let mut runs = Vec::new();
    for job in spec.jobs() {
        let folder = dir.job(&job.id);
        let Ok(r) = store::read_json::<RunResult>(&folder.join("result.json")) else { continue };
        let timings = Timings::read(&folder);
        let by_stage = timings.as_ref().map(Timings::by_stage);
        let hours = |stages: &[&str]| {
            by_stage.as_ref().map(|t| stages.iter().filter_map(|s| t.get(s)).map(|t| t.core_s).sum::<f64>() / 3600.0)
        };
        let curve = |stage: &str| {
            parse_eval_curve(&std::fs::read_to_string(folder.join(stage).join("evals.csv")).unwrap_or_default())
        };
        let run =
            |method: String, curve: Vec<(u64, f64)>, final_return: f64, env_steps: u64, stages: &[&str]| SeedRun {
                core_hours: hours(stages),
                method,
                task: r.task.clone(),
                trajectories: r.trajectories,
                seed: r.seed,
                curve,
                final_return,
                env_steps,
                expert_return: r.expert_return,
                random_return: r.random_return,
            };
        let bicql_stages = ["demonstrations", "irl", "sac", "audit, figure and clip"];
        runs.push(run(
            format!("BiCQL-ML ({})", job.preset.name()),
            curve("sac"),
            r.final_return,
            r.env_steps,
            &bicql_stages,
        ));
        let mut online = |method: &str, stage: &str, f: f64, stages: &[&str]| {
            let c = curve(stage);
            let steps = c.last().map_or(r.env_steps, |p| p.0);
            runs.push(run(method.into(), c, f, steps, stages));
        };
        if let Some(f) = r.dac_final_return {
            online("DAC", "dac", f, &["dac"]);
        }
        if let Some(f) = r.true_reward_control_final_return {
            online("SAC on the true reward", "true-reward", f, &["true-reward"]);
        }
        if let Some(f) = r.iqlearn_sac_final_return {
            online("SAC on IQ-Learn's reward", "iqlearn/sac", f, &["iqlearn", "iqlearn/sac"]);
        }
        if let Some(f) = r.csil_sac_final_return {
            online("SAC on CSIL's reward", "csil/sac", f, &["csil", "csil/sac"]);
        }
        if let Some(f) = r.bc_final_return {
            runs.push(run("BC".into(), Vec::new(), f, 0, &["bc"]));
        }
        if let Some(f) = r.valuedice_final_return {
            runs.push(run("ValueDICE".into(), Vec::new(), f, 0, &["valuedice"]));
        }
        if let Some(f) = r.iqlearn_policy_final_return {
            runs.push(run("IQ-Learn (offline policy)".into(), Vec::new(), f, 0, &["iqlearn"]));
        }
    }
    if runs.is_empty() {
        return Err(ReproduceError::Empty(dir.root.clone()));
    }
    Ok(runs)
}

/// A method's colour, the same in every figure.
fn colour(method: &str) -> RGBColor {
    match method {
        "BiCQL-ML (gated)" => RGBColor(0x1f, 0x77, 0xb4),
        "BiCQL-ML (paper)" => RGBColor(0x17, 0xbe, 0xcf),
        "DAC" => RGBColor(0x8c, 0x56, 0x4b),
        "BC" => RGBColor(0xff, 0x7f, 0x0e),
        "ValueDICE" => RGBColor(0x94, 0x67, 0xbd),
        "SAC on the true reward" => RGBColor(0xbc, 0xbd, 0x22),
        "SAC on IQ-Learn's reward" => RGBColor(0xe3, 0x77, 0xc2),
        "IQ-Learn (offline policy)" => RGBColor(0xf7, 0xb6, 0xd2),
        "SAC on CSIL's reward" => RGBColor(0x9e, 0xda, 0xe5),
        "expert" => RGBColor(0x2c, 0xa0, 0x2c),
        "random" => RGBColor(0xd6, 0x27, 0x28),
        _ => RGBColor(0x7f, 0x7f, 0x7f),
    }
}

/// `(step, mean, std)` over the seeds' curves, on the env steps every seed evaluated at (std: the
/// sample std, 0 for one seed).
///
/// ```
/// let band = bicql_core::reproduce::mean_band(&[vec![(10, 1.0), (20, 3.0)], vec![(10, 3.0)]]);
/// assert_eq!(band, vec![(10, 2.0, 2f64.sqrt())]);
/// ```
pub fn mean_band(curves: &[Vec<(u64, f64)>]) -> Vec<(u64, f64, f64)> {
    at_common_steps(curves)
        .into_iter()
        .map(|(step, values)| {
            let (m, sd) = mean_sd_sample(&values);
            (step, m, sd)
        })
        .collect()
}

/// The curves' values at each env step that every curve has, in the first curve's order:
/// `(step, one value per curve)`.
///
/// ```
/// let at = bicql_core::reproduce::at_common_steps(&[vec![(10, 1.0), (20, 3.0)], vec![(10, 3.0)]]);
/// assert_eq!(at, vec![(10, vec![1.0, 3.0])]);
/// ```
pub fn at_common_steps(curves: &[Vec<(u64, f64)>]) -> Vec<(u64, Vec<f64>)> {
    let Some(first) = curves.first() else { return Vec::new() };
    first
        .iter()
        .filter_map(|&(step, _)| {
            let values: Vec<f64> = curves.iter().filter_map(|c| c.iter().find(|p| p.0 == step).map(|p| p.1)).collect();
            (values.len() == curves.len()).then_some((step, values))
        })
        .collect()
}

/// What [`write_all`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// The figures (SVG and PNG of each data regime).
    pub figures: Vec<PathBuf>,
    /// `curves.csv`: every seed's curve.
    pub curves: PathBuf,
    /// `results.md`: the table (and the figures).
    pub results: PathBuf,
    /// The table's markdown.
    pub table: String,
}

/// Writes into `out`: `figure-<N>traj.svg` and `.png` per data regime, `curves.csv` and
/// `results.md`.
pub fn write_all(runs: &[SeedRun], out: &Path) -> Result<Written, ReproduceError> {
    std::fs::create_dir_all(out).map_err(|source| StoreError::Io {
        action: "create the folder",
        path: out.to_path_buf(),
        source,
    })?;
    // regime → task → method → seed runs
    let mut grid: BTreeMap<usize, BTreeMap<&str, BTreeMap<&str, Vec<&SeedRun>>>> = BTreeMap::new();
    for r in runs {
        grid.entry(r.trajectories).or_default().entry(&r.task).or_default().entry(&r.method).or_default().push(r);
    }
    let mut figures = Vec::new();
    for (trajectories, tasks) in &grid {
        let stem = format!("figure-{trajectories}traj");
        let svg_path = out.join(format!("{stem}.svg"));
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, FIGURE_SIZE).into_drawing_area();
            draw_figure(root, *trajectories, tasks)
                .map_err(|e| ReproduceError::Draw { path: svg_path.clone(), message: e.to_string() })?;
        }
        store::write_atomic(&svg_path, svg.as_bytes())?;
        // The PNG goes to a temporary name and is renamed, as every other file.
        let png_path = out.join(format!("{stem}.png"));
        let tmp = out.join(format!(".{stem}.tmp.png"));
        {
            let root = BitMapBackend::new(&tmp, FIGURE_SIZE).into_drawing_area();
            draw_figure(root, *trajectories, tasks)
                .map_err(|e| ReproduceError::Draw { path: png_path.clone(), message: e.to_string() })?;
        }
        std::fs::rename(&tmp, &png_path).map_err(|source| StoreError::Io {
            action: "rename a temporary file onto",
            path: png_path.clone(),
            source,
        })?;
        figures.push(svg_path);
        figures.push(png_path);
    }
    let curves = out.join("curves.csv");
    store::write_atomic(&curves, curves_csv(runs).as_bytes())?;
    let table = table(&grid);
    let mut md = String::from("# Results\n\n");
    md.push_str(&table);
    md.push('\n');
    for f in figures.iter().filter(|f| f.extension().is_some_and(|e| e == "svg")) {
        let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let _ = writeln!(md, "![{name}]({name})\n");
    }
    md.push_str("Every seed's curve: `curves.csv`.\n");
    let results = out.join("results.md");
    store::write_atomic(&results, md.as_bytes())?;
    Ok(Written { figures, curves, results, table })
}

type Methods<'a> = BTreeMap<&'a str, Vec<&'a SeedRun>>;

/// `(env step, mean, std)` over seeds ([`mean_band`]).
type Band = Vec<(u64, f64, f64)>;

/// `method,task,trajectories,seed,env_step,return,normalised`: every evaluation of every seed;
/// the offline methods as one row at env step 0 with their final return.
pub fn curves_csv(runs: &[SeedRun]) -> String {
    let mut s = String::from("method,task,trajectories,seed,env_step,return,normalised\n");
    for r in runs {
        let points = if r.curve.is_empty() { vec![(0, r.final_return)] } else { r.curve.clone() };
        for (step, ret) in points {
            let _ = writeln!(
                s,
                "{},{},{},{},{step},{ret},{}",
                r.method,
                r.task,
                r.trajectories,
                r.seed,
                normalized_score(ret, r.random_return, r.expert_return)
            );
        }
    }
    s
}

/// The markdown table: per regime, task and method, the final normalised score (mean ± sample
/// std over seeds), env steps to 90 % of the expert, env steps used and core-hours per seed; then
/// the core-hours of the whole sweep.
fn table(grid: &BTreeMap<usize, BTreeMap<&str, Methods<'_>>>) -> String {
    let mut m = String::from(
        "Final normalised score 100·(R − R_random)/(R_expert − R_random) of the last evaluation, mean ± std \
         over seeds (sample std; the mean alone for one seed); env steps to 90: the first evaluation at a normalised score of 90, median over \
         the seeds that reached it (how many did, in brackets); env steps used: per seed (offline methods: 0); \
         core-hours: mean per seed, from the jobs' `timings.json` (wall time × threads of the stages that made \
         the method's result).\n\n\
         | trajectories | task | method | seeds | final normalised | env steps to 90 | env steps used | core-hours per seed |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let (mut sweep_hours, mut timed, mut all) = (0.0, 0, 0);
    for (trajectories, tasks) in grid {
        for (task, methods) in tasks {
            for (method, seeds) in methods {
                let scores: Vec<f64> = seeds.iter().map(|s| s.normalised()).collect();
                let score = mean_sd_text(&scores);
                let mut reached: Vec<u64> = seeds.iter().filter_map(|s| s.steps_to_90()).collect();
                reached.sort_unstable();
                let to_90 = if seeds.iter().all(|s| s.curve.is_empty()) {
                    "- (offline)".to_string()
                } else if reached.is_empty() {
                    format!("not reached (0/{})", seeds.len())
                } else {
                    format!("{} ({}/{})", reached[reached.len() / 2], reached.len(), seeds.len())
                };
                let used = seeds.iter().map(|s| s.env_steps).max().unwrap_or(0);
                let hours: Vec<f64> = seeds.iter().filter_map(|s| s.core_hours).collect();
                (sweep_hours, timed, all) =
                    (sweep_hours + hours.iter().sum::<f64>(), timed + hours.len(), all + seeds.len());
                let per_seed = if hours.is_empty() {
                    "-".to_string()
                } else {
                    format!("{:.2}", hours.iter().sum::<f64>() / hours.len() as f64)
                };
                let _ = writeln!(
                    m,
                    "| {trajectories} | {task} | {method} | {} | {score} | {to_90} | {used} | {per_seed} |",
                    seeds.len()
                );
            }
        }
    }
    if timed > 0 {
        let _ =
            writeln!(m, "\nThe sweep took **{sweep_hours:.1} core-hours** ({timed} of its {all} method runs timed).");
    }
    m
}

const FIGURE_SIZE: (u32, u32) = (1600, 480);

/// An env-step tick: `500`, `2.5k`, `300k`, `1M`.
fn step_label(x: f64) -> String {
    let trim = |v: f64| format!("{v:.1}").trim_end_matches(".0").to_string();
    if x.abs() >= 1e6 {
        format!("{}M", trim(x / 1e6))
    } else if x.abs() >= 1e3 {
        format!("{}k", trim(x / 1e3))
    } else {
        format!("{x:.0}")
    }
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded DejaVu Sans is a valid font; were it not, text would fail to draw and
        // the error would name the figure.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// One figure: a title, a panel per task, a legend in each panel.
fn draw_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    trajectories: usize,
    tasks: &BTreeMap<&str, Methods<'_>>,
) -> Result<(), Box<dyn std::error::Error + 'static>>
where
    DB::ErrorType: 'static,
{
    register_font();
    root.fill(&WHITE)?;
    let title = format!(
        "{} — true return vs env steps: mean over seeds, band ± 1 std (sample)",
        crate::pipeline::trajectories_text(trajectories)
    );
    let (top, body) = root.split_vertically(40);
    top.draw(&Text::new(title, (20, 10), ("sans-serif", 22).into_font()))?;
    let panels = body.split_evenly((1, tasks.len().max(1)));
    for (panel, (task, methods)) in panels.iter().zip(tasks) {
        draw_panel(panel, task, methods)?;
    }
    root.present()?;
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    task: &str,
    methods: &Methods<'_>,
) -> Result<(), Box<dyn std::error::Error + 'static>>
where
    DB::ErrorType: 'static,
{
    let any = methods.values().flatten().next();
    let (expert, random) = any.map_or((1.0, 0.0), |r| (r.expert_return, r.random_return));
    let bands: Vec<(&str, Band)> = methods
        .iter()
        .filter(|(_, seeds)| seeds.iter().any(|s| !s.curve.is_empty()))
        .map(|(m, seeds)| (*m, mean_band(&seeds.iter().map(|s| s.curve.clone()).collect::<Vec<_>>())))
        .collect();
    let levels: Vec<(String, f64)> = methods
        .iter()
        .filter(|(_, seeds)| seeds.iter().all(|s| s.curve.is_empty()))
        .map(|(m, seeds)| (m.to_string(), mean_sd_sample(&seeds.iter().map(|s| s.final_return).collect::<Vec<_>>()).0))
        .chain([("expert".to_string(), expert), ("random".to_string(), random)])
        .collect();
    let x_max = bands.iter().flat_map(|(_, b)| b.iter().map(|p| p.0)).max().unwrap_or(1).max(1) as f64;
    let ys =
        bands.iter().flat_map(|(_, b)| b.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2])).chain(levels.iter().map(|l| l.1));
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| (lo.min(y), hi.max(y)));
    let pad = ((hi - lo) * 0.05).max(1.0);
    // (A curve of ±1e308 makes its band infinite, and the axis would never be laid out.)
    if !((lo - pad).is_finite() && (hi + pad).is_finite()) {
        return Err(format!(
            "{task}: the returns to draw reach {lo:e} to {hi:e}, beyond what a figure's axis can hold; \
             a run's evals.csv or result.json holds a number no return is"
        )
        .into());
    }
    let name = task.parse::<bicql_envs::Task>().map_or(task.to_string(), |t| t.gym_id().to_string());
    let seeds = methods.values().map(|s| s.len()).max().unwrap_or(0);
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{name} ({seeds} seed{})", if seeds == 1 { "" } else { "s" }), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .y_desc("true return")
        .x_labels(5)
        .y_labels(6)
        .x_label_formatter(&|x| step_label(*x))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style(("sans-serif", 13))
        .draw()?;
    for (method, band) in &bands {
        let c = colour(method);
        if band.iter().any(|p| p.2 > 0.0) {
            let upper = band.iter().map(|p| (p.0 as f64, p.1 + p.2));
            let lower = band.iter().rev().map(|p| (p.0 as f64, p.1 - p.2));
            chart.draw_series(std::iter::once(Polygon::new(upper.chain(lower).collect::<Vec<_>>(), c.mix(0.2))))?;
        }
        chart
            .draw_series(LineSeries::new(band.iter().map(|p| (p.0 as f64, p.1)), c.stroke_width(2)))?
            .label(*method)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    for (label, y) in &levels {
        let c = colour(label);
        // Dashed: a level, not a curve.
        let dashes = (0..40).map(|k| {
            let x0 = x_max * k as f64 / 40.0;
            PathElement::new([(x0, *y), (x0 + x_max / 80.0, *y)], c.stroke_width(2))
        });
        chart
            .draw_series(dashes)?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 6, y), (x + 12, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 12))
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(method: &str, task: &str, seed: u64, curve: Vec<(u64, f64)>, final_return: f64) -> SeedRun {
        SeedRun {
            method: method.into(),
            task: task.into(),
            trajectories: 1,
            seed,
            env_steps: curve.last().map_or(0, |p| p.0),
            curve,
            final_return,
            expert_return: 110.0,
            random_return: 10.0,
            core_hours: Some(0.5),
        }
    }

    #[test]
    fn env_steps_are_labelled_in_thousands_and_millions() {
        assert_eq!([0.0, 500.0, 2500.0, 300_000.0, 1e6].map(step_label), ["0", "500", "2.5k", "300k", "1M"]);
    }

    #[test]
    fn the_figures_the_csv_and_the_table_hold_every_method_and_seed() {
        let runs = vec![
            run("BiCQL-ML (gated)", "hopper", 0, vec![(1000, 20.0), (2000, 100.0)], 100.0),
            run("BiCQL-ML (gated)", "hopper", 1, vec![(1000, 40.0), (2000, 60.0)], 60.0),
            run("BC", "hopper", 0, Vec::new(), 30.0),
            run("BC", "hopper", 1, Vec::new(), 50.0),
            SeedRun { core_hours: None, ..run("BiCQL-ML (gated)", "ant", 0, vec![(1000, 10.0), (2000, 20.0)], 20.0) },
        ];
        let out = std::env::temp_dir().join(format!("bicql-reproduce-test-{}", std::process::id()));
        let written = write_all(&runs, &out).unwrap();
        assert_eq!(written.figures.len(), 2);
        let svg = std::fs::read_to_string(out.join("figure-1traj.svg")).unwrap();
        for text in
            ["Hopper-v4 (2 seeds)", "Ant-v4 (1 seed)", "BiCQL-ML (gated)", "BC", "expert", "random", "band ± 1 std"]
        {
            assert!(svg.contains(text), "{text} not in the SVG");
        }
        let png = std::fs::read(out.join("figure-1traj.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let csv = std::fs::read_to_string(&written.curves).unwrap();
        assert_eq!(csv.lines().count(), 1 + 2 + 2 + 1 + 1 + 2);
        assert!(csv.contains("BiCQL-ML (gated),hopper,1,1,2000,60,50\n"), "{csv}");
        // Hopper's learner: normalised 90 and 50 → 70 ± 28.3; seed 0 reached 90 at 2000 env steps.
        assert!(
            written.table.contains("| 1 | hopper | BiCQL-ML (gated) | 2 | 70.0 ± 28.3 | 2000 (1/2) | 2000 | 0.50 |"),
            "{}",
            written.table
        );
        assert!(written.table.contains("| 1 | hopper | BC | 2 | 30.0 ± 14.1 | - (offline) | 0 |"), "{}", written.table);
        assert!(
            written.table.contains("| 1 | ant | BiCQL-ML (gated) | 1 | 10.0 | not reached (0/1) | 2000 | - |"),
            "{}",
            written.table
        );
        // Four of the five method runs carry their timings (0.5 core-hours each).
        assert!(written.table.contains("The sweep took **2.0 core-hours** (4 of its 5 method runs timed)."));
        std::fs::remove_dir_all(&out).unwrap();
    }
}
