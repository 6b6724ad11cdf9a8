//! Progress bars for long work (indicatif), hidden when asked to be quiet or not on a terminal.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` units, or a hidden one when `quiet`.
pub fn bar(len: u64, quiet: bool, what: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{what} [{{bar:40}}] {{pos}}/{{len}} {{msg}} (elapsed {{elapsed}}, ETA {{eta}})"
        ))
        .expect("static template")
        .progress_chars("=> "),
    );
    bar
}
