//! Where the shipped assets are.

use bicql_envs::Task;
use std::path::PathBuf;

/// The shipped policies of `task`: `BICQL_ASSETS/policies/<task>` if set, else the
/// repository's `assets/policies/<task>` (the binary is run from its checkout).
pub fn policies_dir(task: Task) -> PathBuf {
    assets_dir().join("policies").join(task.name())
}

/// The kept policies of `task` that exploited earlier rewards (`assets/audit/<task>`), for
/// `bicql audit`'s bank.
pub fn audit_dir(task: Task) -> PathBuf {
    assets_dir().join("audit").join(task.name())
}

/// `BICQL_ASSETS` if set, else the repository's `assets/`.
fn assets_dir() -> PathBuf {
    std::env::var_os("BICQL_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets"))
}
