//! The project's one progress bar (stderr; hidden when stderr is not a terminal).

pub use indicatif::ProgressBar;
use indicatif::ProgressStyle;

/// A bar of `len` steps labelled `what`; `set_message` text is shown after the count.
pub fn bar(len: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{what} [{{bar:30}}] {{pos}}/{{len}}{{msg}} · {{elapsed}} (eta {{eta}})"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b
}
