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
