//! A progress bar for long replays on stderr: redrawn in place twice a second when stderr is
//! a terminal, otherwise one line per 10 % of the frames (logs stay short).

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Counters the vehicles bump and the bar reads.
#[derive(Debug, Default)]
pub struct Progress {
    /// Frames driven so far (all vehicles).
    pub frames: AtomicU64,
    done: AtomicBool,
}

impl Progress {
    /// Marks the drive finished (the bar prints its last line and stops).
    pub fn finish(&self) {
        self.done.store(true, Ordering::SeqCst);
    }
}

fn bar(frames: u64, total: u64, elapsed: Duration) -> String {
    let total = total.max(1);
    let filled = (frames.min(total) * 30 / total) as usize;
    format!(
        "replay [{}{}] {frames}/{total} frames, {:.0} frames/s",
        "=".repeat(filled),
        " ".repeat(30 - filled),
        frames as f64 / elapsed.as_secs_f64().max(1e-9)
    )
}

/// Spawns the bar for `total` frames; it ends after [`Progress::finish`].
pub fn spawn_bar(progress: Arc<Progress>, total: u64) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let start = Instant::now();
        let tty = std::io::stderr().is_terminal();
        let mut next_decile = 1;
        loop {
            let done = progress.done.load(Ordering::SeqCst);
            let frames = progress.frames.load(Ordering::Relaxed);
            let line = bar(frames, total, start.elapsed());
            {
                let mut err = std::io::stderr().lock();
                if tty {
                    let _ = write!(err, "\r{line}");
                    if done {
                        let _ = writeln!(err);
                    }
                } else if frames * 10 >= next_decile * total.max(1) || done {
                    let _ = writeln!(err, "{line}");
                    while next_decile <= 10 && frames * 10 >= next_decile * total.max(1) {
                        next_decile += 1;
                    }
                }
            }
            if done {
                return;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bar_fills_with_the_frames() {
        let s = bar(15, 30, Duration::from_secs(1));
        assert!(
            s.contains(&format!("[{}{}]", "=".repeat(15), " ".repeat(15))),
            "{s}"
        );
        assert!(s.contains("15/30 frames, 15 frames/s"), "{s}");
        assert!(bar(40, 30, Duration::from_secs(1)).contains(&"=".repeat(30)));
    }
}
