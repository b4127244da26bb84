//! Where a run's time goes: the wall-clock and core seconds of each stage of a [`bicql
//! run`](crate::pipeline::run), in the run folder's `timings.json`, so that what a grid cell or a
//! sweep costs is read off the runs that made it rather than estimated.
//!
//! A [`StageClock`] takes laps: each lap's time goes to the stage that just ended, and the file is
//! rewritten (atomically) after every lap. A resumed run adds its laps to the file's, so the
//! totals are those of the whole run. An invocation ended by a kill takes no lap: the online
//! stages (SAC, DAC, the control, SAC on a peer's reward) keep their own count of wall time up to
//! their last checkpoint, and their entry is raised to it ([`StageClock::lap_covering`]), so
//! what a kill threw away (the steps after the last checkpoint) is all they miss; an offline
//! stage (BiCQL-ML, BC, ValueDICE, IQ-Learn, CSIL) killed and resumed counts its last invocation
//! alone. A stage found finished adds only the seconds it took to load it, but for the online
//! stages' own count. Core seconds are wall seconds × the thread count of the pool: what the run
//! held, which on two threads is more than it kept busy. `timings.json` measures the machine, not
//! the result, so it is the one file of a run folder that differs between two runs of the same
//! seed.
//!
//! ```
//! use bicql_core::timing::StageClock;
//! let dir = std::env::temp_dir().join(format!("bicql-timing-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//! let mut clock = StageClock::start(&dir);
//! clock.lap("irl")?;
//! clock.lap("sac")?;
//! let again = StageClock::start(&dir); // a resumed run keeps the earlier laps
//! assert_eq!(again.timings().stages.len(), 2);
//! assert!(again.timings().total().core_s >= 0.0);
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::store::{self, StoreError};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The file's name in a run folder.
pub const TIMINGS_FILE: &str = "timings.json";

/// One stage's time, summed over every invocation that worked on it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTime {
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// Wall-clock seconds × the pool's thread count in each lap.
    pub core_s: f64,
}

/// `timings.json`: each stage's time, in the order the stages first ran.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Stage name (the stage's folder: `irl`, `sac`, `dac`, `iqlearn/sac`, …) → its time.
    pub stages: Vec<(String, StageTime)>,
    /// The `gemm` crate's kernel family on the CPUs of the invocations that worked on the run
    /// ([`simd_level`](crate::nn::bench::simd_level): `avx512f`, `avx2+fma`), each once, in the
    /// order first seen. The numbers of a run are those of any CPU with the same family; a run
    /// that lists two was resumed on another kind of CPU, and its numbers after that resume are
    /// that CPU's. Empty in files from before it was recorded.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub kernels: Vec<String>,
}

impl Timings {
    /// Reads a run folder's `timings.json`; `None` when there is none or it cannot be read (runs
    /// from before the file existed).
    pub fn read(run: &Path) -> Option<Timings> {
        store::read_json(&run.join(TIMINGS_FILE)).ok()
    }

    /// The sum over the stages.
    pub fn total(&self) -> StageTime {
        self.stages.iter().fold(StageTime::default(), |t, (_, s)| StageTime {
            wall_s: t.wall_s + s.wall_s,
            core_s: t.core_s + s.core_s,
        })
    }

    /// The stages' times by name (a stage listed twice is summed).
    pub fn by_stage(&self) -> BTreeMap<&str, StageTime> {
        let mut out = BTreeMap::<&str, StageTime>::new();
        for (name, t) in &self.stages {
            let e = out.entry(name.as_str()).or_default();
            e.wall_s += t.wall_s;
            e.core_s += t.core_s;
        }
        out
    }

    /// A markdown table: each stage's wall time, its share and its core-hours, and the total.
    pub fn markdown(&self) -> String {
        let total = self.total();
        let mut m = String::from("| stage | wall time | share | core-hours |\n|---|---|---|---|\n");
        for (name, t) in &self.stages {
            let share = if total.wall_s > 0.0 { 100.0 * t.wall_s / total.wall_s } else { 0.0 };
            let _ = writeln!(m, "| `{name}` | {} | {share:.0} % | {:.2} |", clock_text(t.wall_s), t.core_s / 3600.0);
        }
        let _ = writeln!(m, "| **in all** | **{}** | | **{:.2}** |", clock_text(total.wall_s), total.core_s / 3600.0);
        m
    }
}

/// `1 h 02 min`, `12 min 05 s` or `42 s`.
pub fn clock_text(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec} s"),
        (0, min, sec) => format!("{min} min {sec:02} s"),
        (h, min, _) => format!("{h} h {min:02} min"),
    }
}

/// Adds this CPU's kernel family to `timings` when it is not there yet; whether it was added.
fn record_kernels(timings: &mut Timings) -> bool {
    let kernels = crate::nn::bench::simd_level();
    let new = !timings.kernels.iter().any(|k| k == kernels);
    if new {
        timings.kernels.push(kernels.to_string());
    }
    new
}

/// Laps of a run's stages, written to `timings.json` after each one.
#[derive(Debug)]
pub struct StageClock {
    path: PathBuf,
    timings: Timings,
    since: Instant,
}

impl StageClock {
    /// Starts the clock for the run folder `out`, keeping the laps of earlier invocations. A
    /// `timings.json` that cannot be read is set aside as `timings.json.unreadable` (with a
    /// warning) and the count starts again: it is a measurement, never a reason to stop a run.
    /// This CPU's kernel family is recorded at once (in [`Timings::kernels`], when new), so an
    /// invocation killed before its first lap still says which CPU its checkpoints came from.
    pub fn start(out: &Path) -> StageClock {
        let path = out.join(TIMINGS_FILE);
        let mut timings = match std::fs::read(&path) {
            Err(_) => Timings::default(),
            Ok(bytes) => serde_json::from_slice(&bytes).unwrap_or_else(|e| {
                let aside = out.join(format!("{TIMINGS_FILE}.unreadable"));
                log::warn!("{} is not a timings file ({e}); set aside as {}", path.display(), aside.display());
                let _ = std::fs::rename(&path, &aside);
                Timings::default()
            }),
        };
        if record_kernels(&mut timings) {
            if let Err(e) = store::write_json(&path, &timings) {
                log::warn!("could not record this CPU's kernels in {}: {e}", path.display());
            }
        }
        StageClock { path, timings, since: Instant::now() }
    }

    /// Gives the time since the last lap (or the start) to `stage` and rewrites the file.
    pub fn lap(&mut self, stage: &str) -> Result<(), StoreError> {
        self.lap_covering(stage, 0.0)
    }

    /// As [`lap`](Self::lap), for a stage that keeps its own count of wall time over every
    /// invocation up to its last checkpoint (a SAC loop's `summary.json` `wall_s`): where the
    /// laps come to less, the stage's entry is raised to that count (its core seconds at this
    /// pool's thread count). The laps alone would miss what an invocation ended by a kill did up
    /// to its checkpoint (it takes no lap), and all of a stage run before this file existed.
    ///
    /// ```
    /// use bicql_core::timing::StageClock;
    /// let dir = std::env::temp_dir().join(format!("bicql-timing-covering-{}", std::process::id()));
    /// std::fs::create_dir_all(&dir)?;
    /// let mut clock = StageClock::start(&dir);
    /// // SAC resumed from a checkpoint that 3,600 s of an earlier, killed invocation had reached.
    /// clock.lap_covering("sac", 3600.0 + 0.01)?;
    /// let sac = clock.timings().by_stage()["sac"];
    /// assert!(sac.wall_s >= 3600.0 && sac.wall_s < 3601.0);
    /// # std::fs::remove_dir_all(&dir)?;
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn lap_covering(&mut self, stage: &str, own_wall_s: f64) -> Result<(), StoreError> {
        let threads = rayon::current_num_threads() as f64;
        let wall_s = self.since.elapsed().as_secs_f64();
        let i = match self.timings.stages.iter().position(|(name, _)| name == stage) {
            Some(i) => i,
            None => {
                self.timings.stages.push((stage.to_string(), StageTime::default()));
                self.timings.stages.len() - 1
            }
        };
        let t = &mut self.timings.stages[i].1;
        t.wall_s += wall_s;
        t.core_s += wall_s * threads;
        if t.wall_s < own_wall_s {
            t.wall_s = own_wall_s;
            t.core_s = t.core_s.max(own_wall_s * threads);
        }
        record_kernels(&mut self.timings);
        store::write_json(&self.path, &self.timings)?;
        self.since = Instant::now();
        Ok(())
    }

    /// The laps so far, earlier invocations' included.
    pub fn timings(&self) -> &Timings {
        &self.timings
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laps_add_up_over_resumes_and_a_broken_file_is_set_aside() {
        let dir = std::env::temp_dir().join(format!("bicql-timing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut clock = StageClock::start(&dir);
        std::thread::sleep(std::time::Duration::from_millis(20));
        clock.lap("irl").unwrap();
        clock.lap("sac").unwrap();
        let first = clock.timings().clone();
        assert_eq!(first.stages.iter().map(|s| s.0.as_str()).collect::<Vec<_>>(), ["irl", "sac"]);
        assert_eq!(first.kernels, [crate::nn::bench::simd_level()], "this CPU's kernel family, once");
        assert!(first.stages[0].1.wall_s >= 0.02);
        assert!(first.stages[0].1.core_s >= first.stages[0].1.wall_s);

        // A second invocation adds to the same stages, in the same order.
        let mut again = StageClock::start(&dir);
        assert_eq!(again.timings(), &first);
        std::thread::sleep(std::time::Duration::from_millis(20));
        again.lap("sac").unwrap();
        let read = Timings::read(&dir).unwrap();
        assert_eq!(read.stages.len(), 2);
        assert!(read.stages[1].1.wall_s >= first.stages[1].1.wall_s + 0.02);
        let total = read.total();
        assert!((total.wall_s - read.stages[0].1.wall_s - read.stages[1].1.wall_s).abs() < 1e-9);
        assert!(read.markdown().contains("| `sac` |") && read.markdown().contains("**in all**"));

        std::fs::write(dir.join(TIMINGS_FILE), b"{ not json").unwrap();
        let fresh = StageClock::start(&dir);
        assert!(fresh.timings().stages.is_empty());
        // Started, not yet lapped: the file already names this CPU's kernels.
        assert_eq!(Timings::read(&dir).unwrap().kernels, [crate::nn::bench::simd_level()]);
        assert_eq!(std::fs::read(dir.join("timings.json.unreadable")).unwrap(), b"{ not json");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_stages_own_count_raises_its_laps_and_never_lowers_them() {
        let dir = std::env::temp_dir().join(format!("bicql-timing-own-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let threads = rayon::current_num_threads() as f64;
        let mut clock = StageClock::start(&dir);
        // A SAC stage killed after its checkpoint at 100 s of its own count, then resumed and
        // finished 50 s later: the laps saw only the resumed invocation.
        clock.lap_covering("sac", 150.0).unwrap();
        let sac = Timings::read(&dir).unwrap().by_stage()["sac"];
        assert!((150.0..151.0).contains(&sac.wall_s), "{sac:?}");
        assert!((sac.core_s - 150.0 * threads).abs() < threads, "{sac:?}");
        // Found finished on the next invocation: its count is already there, nothing is lowered.
        let mut again = StageClock::start(&dir);
        std::thread::sleep(std::time::Duration::from_millis(20));
        again.lap_covering("sac", 150.0).unwrap();
        let after = Timings::read(&dir).unwrap().by_stage()["sac"];
        assert!(after.wall_s >= sac.wall_s + 0.02 && after.wall_s < sac.wall_s + 1.0, "{after:?}");
        // A plain lap is a lap with no count of its own.
        again.lap("bc").unwrap();
        assert!(Timings::read(&dir).unwrap().by_stage()["bc"].wall_s < 1.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn clock_text_reads_like_a_clock() {
        assert_eq!(clock_text(42.4), "42 s");
        assert_eq!(clock_text(725.0), "12 min 05 s");
        assert_eq!(clock_text(3720.0), "1 h 02 min");
    }
}
