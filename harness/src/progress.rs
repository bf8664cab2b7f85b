//! Every progress bar of the command line, drawn through one `MultiProgress` so that the bars of
//! artifacts made side by side (a sweep trains several policies at once) stack instead of
//! overwriting each other. Off a terminal indicatif draws nothing.

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::sync::LazyLock;

static BARS: LazyLock<MultiProgress> = LazyLock::new(MultiProgress::new);

/// A bar of `len` steps: `{label} [====  ] pos/len {rate} eta {eta} {message}`. `rate` is an
/// indicatif key such as `per_sec` or `elapsed`.
pub fn bar(len: u64, label: &str, rate: &str) -> ProgressBar {
    let bar = BARS.add(ProgressBar::new(len));
    let template = format!("{{spinner}} {label:<9} [{{bar:30}}] {{pos}}/{{len}} {{{rate}}} eta {{eta}} {{msg}}");
    bar.set_style(ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()));
    bar
}
