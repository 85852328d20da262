//! Progress bars for long work (hidden when not asked for, e.g. in tests or `--quiet`).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` items labelled `what`; a hidden bar when `show` is false.
pub fn bar(len: u64, what: &str, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{prefix:>8} [{bar:30}] {pos}/{len} {msg} ({eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}
