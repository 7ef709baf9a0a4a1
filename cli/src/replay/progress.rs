//! The replay's progress on stderr: an `indicatif` bar (frames, rate, ETA) when stderr is a
//! terminal, otherwise one line per 10 % of the frames (logs stay short).

use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

/// The frames driven so far, shown as they are counted. A hidden one counts and shows nothing.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
    total: u64,
    /// The next tenth of `total` a log line is printed at (no terminal only).
    next_decile: Option<AtomicU64>,
}

const TEMPLATE: &str =
    "replay [{wide_bar}] {pos}/{len} frames, {per_sec:.0}, elapsed {elapsed}, ETA {eta}";

impl Progress {
    /// Progress over `total` frames, drawn when `show`.
    pub fn new(total: u64, show: bool) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = if show && tty {
            let bar = ProgressBar::new(total);
            if let Ok(style) = ProgressStyle::with_template(TEMPLATE) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar.enable_steady_tick(Duration::from_millis(500));
            bar
        } else {
            ProgressBar::hidden()
        };
        bar.set_length(total);
        Self {
            bar,
            total,
            next_decile: (show && !tty).then(|| AtomicU64::new(1)),
        }
    }

    /// Counts one frame.
    pub fn inc(&self) {
        self.bar.inc(1);
        let Some(next) = &self.next_decile else {
            return;
        };
        let frames = self.bar.position();
        let decile = next.load(Ordering::Relaxed);
        if decile <= 10
            && frames * 10 >= decile * self.total.max(1)
            && next
                .compare_exchange(decile, decile + 1, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            eprintln!("{}", self.line());
        }
    }

    /// The drive finished: the bar shows its last state and stops.
    pub fn finish(&self) {
        self.bar.finish();
    }

    /// One log line: frames, total, rate.
    fn line(&self) -> String {
        let elapsed = self.bar.elapsed().as_secs_f64().max(1e-9);
        format!(
            "replay {}/{} frames, {:.0} frames/s",
            self.bar.position(),
            self.total,
            self.bar.position() as f64 / elapsed
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_counted_when_hidden_or_logged() {
        for show in [false, true] {
            let p = Progress::new(30, show);
            for _ in 0..15 {
                p.inc();
            }
            assert_eq!(p.bar.position(), 15);
            assert!(p.line().starts_with("replay 15/30 frames"), "{}", p.line());
            p.finish();
        }
    }
}
