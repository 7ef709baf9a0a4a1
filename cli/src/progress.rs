//! Progress of long runs (replays, uploads, inference) on stderr: an `indicatif` bar (count,
//! rate, ETA) when stderr is a terminal, otherwise one line per 10 % when asked for (logs stay
//! short).

use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

/// Items done so far, shown as they are counted. A hidden one counts and shows nothing.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
    label: &'static str,
    unit: &'static str,
    total: u64,
    /// The next tenth of `total` a log line is printed at (no terminal only).
    next_decile: Option<AtomicU64>,
}

/// Whether stderr is a terminal (a bar is drawn there; elsewhere only log lines are).
pub fn stderr_is_terminal() -> bool {
    std::io::stderr().is_terminal()
}

impl Progress {
    /// Progress of `label` over `total` items called `unit` (plural), drawn when `show`: a bar
    /// on a terminal, a line per 10 % otherwise.
    pub fn new(label: &'static str, unit: &'static str, total: u64, show: bool) -> Self {
        let tty = stderr_is_terminal();
        let bar = if show && tty {
            let bar = ProgressBar::new(total);
            let template = format!(
                "{label} [{{wide_bar}}] {{pos}}/{{len}} {unit}, {{rate}}, elapsed {{elapsed}}, ETA {{eta}} {{msg}}"
            );
            if let Ok(style) = ProgressStyle::with_template(&template) {
                let style = style.with_key(
                    "rate",
                    |state: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.0}/s", state.per_sec());
                    },
                );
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
            label,
            unit,
            total,
            next_decile: (show && !tty).then(|| AtomicU64::new(1)),
        }
    }

    /// Counts one item.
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

    /// Sets the count (for progress over time rather than items).
    pub fn set(&self, position: u64) {
        self.bar.set_position(position.min(self.total));
    }

    /// Shows `message` after the bar (live figures).
    pub fn message(&self, message: String) {
        self.bar.set_message(message);
    }

    /// The run finished: the bar is cleared (the caller prints its summary).
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }

    /// One log line: count, total, rate.
    fn line(&self) -> String {
        let elapsed = self.bar.elapsed().as_secs_f64().max(1e-9);
        format!(
            "{} {}/{} {}, {:.0} {}/s",
            self.label,
            self.bar.position(),
            self.total,
            self.unit,
            self.bar.position() as f64 / elapsed,
            self.unit
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_counted_when_hidden_or_logged() {
        for show in [false, true] {
            let p = Progress::new("replay", "frames", 30, show);
            for _ in 0..15 {
                p.inc();
            }
            assert_eq!(p.bar.position(), 15);
            assert!(p.line().starts_with("replay 15/30 frames"), "{}", p.line());
            p.finish();
        }
    }
}
