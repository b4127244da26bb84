//! How much compute a run may spend: one name for the whole pipeline, resolved by each
//! learner's `XConfig::for_budget` next to its `Default` (e.g.
//! [`crate::bicql::BiCqlConfig::for_budget`], [`crate::sac::SacConfig::for_budget`]).
//!
//! ```
//! use bicql_core::budget::Budget;
//! let b: Budget = "quick".parse()?;
//! assert_eq!(b, Budget::Quick);
//! assert_eq!(Budget::default().to_string(), "default");
//! assert!("huge".parse::<Budget>().unwrap_err().contains("quick, default, full"));
//! # Ok::<(), String>(())
//! ```

use serde::{Deserialize, Serialize};

/// A compute budget, shared by every stage of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Budget {
    /// A few minutes on 2 cores: a smoke run.
    Quick,
    /// The documented default: the main job, 40 minutes (Hopper) to 2½ hours (Ant) of one core per
    /// run (SAC's env steps are the task's [`crate::sac::default_env_steps`]).
    #[default]
    Default,
    /// The paper's scale (1M SAC steps).
    Full,
}

impl Budget {
    /// Every budget, by its command-line name.
    pub const ALL: [Budget; 3] = [Budget::Quick, Budget::Default, Budget::Full];

    /// The command-line name (also the name in run folders and `result.json`).
    pub fn name(self) -> &'static str {
        match self {
            Budget::Quick => "quick",
            Budget::Default => "default",
            Budget::Full => "full",
        }
    }
}

impl std::fmt::Display for Budget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Budget {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Budget::ALL
            .into_iter()
            .find(|b| b.name() == s)
            .ok_or_else(|| format!("unknown budget {s:?}; expected one of quick, default, full"))
    }
}
