//! A progress line on stderr: a bar redrawn in place on a terminal, one line per 5 % otherwise.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::Instant;

/// Reports `done / total` items of one task.
pub struct Progress {
    label: String,
    unit: &'static str,
    terminal: bool,
    start: Instant,
    last: Mutex<usize>,
}

impl Progress {
    /// A reporter for `label`, counting `unit`s ("images", "steps").
    pub fn new(label: impl Into<String>, unit: &'static str) -> Self {
        Self {
            label: label.into(),
            unit,
            terminal: std::io::stderr().is_terminal(),
            start: Instant::now(),
            last: Mutex::new(0),
        }
    }

    /// Reports progress (thread-safe); `extra` is appended to the line.
    pub fn update(&self, done: usize, total: usize, extra: &str) {
        let Ok(mut last) = self.last.lock() else {
            return;
        };
        let step = (total / 20).max(1);
        if !self.terminal && done != total && done < *last + step {
            return;
        }
        *last = done;
        let elapsed = self.start.elapsed().as_secs_f64();
        let rate = done as f64 / elapsed.max(1e-9);
        let eta = total.saturating_sub(done) as f64 / rate.max(1e-9);
        let filled = 30 * done / total.max(1);
        let bar = format!("{}{}", "#".repeat(filled), "-".repeat(30 - filled));
        let line = format!(
            "{} [{bar}] {done}/{total} {}, {rate:.1}/s, ETA {eta:.0} s{extra}",
            self.label, self.unit
        );
        let mut err = std::io::stderr().lock();
        if self.terminal {
            let _ = write!(err, "\r{line}\x1b[K");
            if done == total {
                let _ = writeln!(err);
            }
        } else {
            let _ = writeln!(err, "{line}");
        }
    }
}
