//! Progress for people (feature `bars`): `indicatif` bars on a terminal, and a plain line every
//! 5 % (and at the end) when stderr is not a terminal (CI, log files, notebooks). Notes go to
//! stdout, above any bar (or to stderr for a command whose stdout is data). The command line and
//! the Python package show the libraries' progress with it.

use std::io::IsTerminal;
use std::sync::Mutex;

use super::{Progress, Task};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

/// Draws the tasks of one command.
pub struct Bars {
    multi: MultiProgress,
    terminal: bool,
    notes_to_stderr: bool,
}

impl Bars {
    /// Bars on stderr when it is a terminal, plain lines otherwise.
    pub fn new() -> Self {
        Self {
            multi: MultiProgress::with_draw_target(ProgressDrawTarget::stderr()),
            terminal: std::io::stderr().is_terminal(),
            notes_to_stderr: false,
        }
    }

    /// The same, with notes on stderr (for commands that print data on stdout).
    pub fn notes_on_stderr() -> Self {
        Self {
            notes_to_stderr: true,
            ..Self::new()
        }
    }
}

impl Default for Bars {
    fn default() -> Self {
        Self::new()
    }
}

impl Progress for Bars {
    fn task(&self, label: &str, unit: &str) -> Box<dyn Task + '_> {
        if !self.terminal {
            return Box::new(PlainTask {
                label: label.to_string(),
                unit: unit.to_string(),
                start: std::time::Instant::now(),
                last: Mutex::new(None),
            });
        }
        let bar = self.multi.add(ProgressBar::new(0));
        let template = format!(
            "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{rate}}, ETA {{eta}}  {{msg}}"
        );
        if let Ok(style) = ProgressStyle::with_template(&template) {
            let style = style
                .with_key(
                    "rate",
                    |state: &ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.1}/s", state.per_sec());
                    },
                )
                .progress_chars("#>-");
            bar.set_style(style);
        }
        bar.set_prefix(label.to_string());
        Box::new(BarTask(bar))
    }

    fn note(&self, line: &str) {
        if self.terminal {
            let _ = self.multi.println(line);
        } else if self.notes_to_stderr {
            eprintln!("{line}");
        } else {
            println!("{line}");
        }
    }
}

struct BarTask(ProgressBar);

impl Task for BarTask {
    fn update(&self, done: usize, total: usize, message: &str) {
        self.0.set_length(total as u64);
        self.0.set_position(done as u64);
        self.0.set_message(message.to_string());
    }
}

impl Drop for BarTask {
    fn drop(&mut self) {
        self.0.finish();
    }
}

/// One line per 5 % of the task (and its last unit).
struct PlainTask {
    label: String,
    unit: String,
    start: std::time::Instant,
    last: Mutex<Option<usize>>,
}

impl Task for PlainTask {
    fn update(&self, done: usize, total: usize, message: &str) {
        let Ok(mut last) = self.last.lock() else {
            return;
        };
        let step = (total / 20).max(1);
        if done != total && last.is_some_and(|l| done < l + step) {
            return;
        }
        *last = Some(done);
        let elapsed = self.start.elapsed().as_secs_f64();
        let rate = done as f64 / elapsed.max(1e-9);
        let eta = total.saturating_sub(done) as f64 / rate.max(1e-9);
        let message = if message.is_empty() {
            String::new()
        } else {
            format!(", {message}")
        };
        eprintln!(
            "{} {done}/{total} {}, {rate:.1}/s, ETA {eta:.0} s{message}",
            self.label, self.unit
        );
    }
}
