//! Progress bars, one style for every long stage.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` units named `unit` (hidden when `quiet`).
pub fn bar(len: u64, unit: &str, quiet: bool) -> ProgressBar {
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(len) };
    let template = format!("{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{msg}}");
    bar.set_style(ProgressStyle::with_template(&template).expect("valid template").progress_chars("=> "));
    bar
}
