//! Progress bars shared by long commands.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar with a label, position, rate and ETA (hidden when stderr is not a terminal).
pub fn bar(label: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>12} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}",
        )
        .expect("static template is valid")
        .progress_chars("=> "),
    );
    bar.set_prefix(label.to_string());
    bar
}
