//! The progress bars of `sweep` and `certify`, and the one rule that keeps
//! them truthful on a terminal: nothing is printed onto a bar's line (every
//! note goes through [`note`], which lifts the bar, prints, and redraws it).
//!
//! A bar draws only where stderr is a terminal. `RIDESWEEP_PROGRESS=always`
//! draws it anyway, as plain text (`\r` before each frame, `\n` after a
//! finished line), which is what the tests read to check that no note lands
//! on a frame and that the bar says "compiling kernels" while the GPU
//! kernels compile.
use std::io::Write;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

/// The environment variable that forces drawing (`always`).
pub const PROGRESS_ENV: &str = "RIDESWEEP_PROGRESS";

/// Where bars draw: the terminal on stderr, or plain stderr when forced.
pub fn draw_target() -> ProgressDrawTarget {
    match std::env::var(PROGRESS_ENV).as_deref() {
        Ok("always") => ProgressDrawTarget::term_like(Box::new(PlainStderr)),
        _ => ProgressDrawTarget::stderr(),
    }
}

/// A new bar of `style` on [`draw_target`] (hidden for `hidden`).
pub fn bar(style: ProgressStyle, hidden: bool) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(None, draw_target());
    bar.set_style(style);
    if hidden {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar
}

/// The spinner shown while the GPU kernels compile.
pub fn compiling_style() -> ProgressStyle {
    ProgressStyle::with_template("{spinner} compiling kernels {elapsed}").expect("valid template")
}

/// Print `line` on stderr on a line of its own, the bar lifted meanwhile.
pub fn note(bar: &ProgressBar, line: &str) {
    bar.suspend(|| eprintln!("{line}"));
}

/// stderr as a terminal of fixed width that cannot move the cursor back:
/// a frame is `\r` + text, a line is text + `\n`.
#[derive(Debug)]
struct PlainStderr;

impl TermLike for PlainStderr {
    fn width(&self) -> u16 {
        100
    }
    fn move_cursor_up(&self, _n: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _n: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _n: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _n: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        writeln!(std::io::stderr(), "{s}")
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        write!(std::io::stderr(), "{s}")
    }
    fn clear_line(&self) -> std::io::Result<()> {
        write!(std::io::stderr(), "\r")
    }
    fn flush(&self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}
