//! The training log `log.jsonl` (one JSON object per logged step) and its loss plots.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Context, Result, TrainError};

/// One line of `log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Steps completed.
    pub step: usize,
    /// Total loss of the step's batch.
    pub loss: f64,
    /// Explicit term.
    pub loss_exp: f64,
    /// Implicit term.
    pub loss_im: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Training throughput since the previous line.
    pub samples_per_s: f64,
    /// Validation loss when validation ran at this step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_loss: Option<f64>,
}

/// Reads a `log.jsonl`, keeping the lines up to `last_step`. A missing file is an empty log; a
/// file that cannot be read or holds a malformed line is an error naming the file and line, so
/// that a log is never silently replaced.
pub fn read_log(path: &Path, last_step: usize) -> Result<Vec<LogLine>> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let mut lines = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let parsed: LogLine = serde_json::from_str(line)
            .with_context(|| format!("{} line {}", path.display(), i + 1))?;
        if parsed.step <= last_step {
            lines.push(parsed);
        }
    }
    Ok(lines)
}

/// The log of a run: the lines so far and the file they are appended to.
#[derive(Debug)]
pub struct TrainLog {
    path: PathBuf,
    lines: Vec<LogLine>,
    file: std::fs::File,
}

impl TrainLog {
    /// Opens `path` for a run at `step`: on a resumed run the lines up to `step` are kept (a
    /// malformed log is an error), on a new run the log starts empty. The file is rewritten
    /// atomically with the kept lines, then appended to.
    pub fn open(path: &Path, step: usize, resumed: bool) -> Result<Self> {
        let lines = if resumed {
            read_log(path, step).context(
                "the run's log cannot be continued (move it aside to start the log afresh)",
            )?
        } else {
            Vec::new()
        };
        let mut text = String::new();
        for line in &lines {
            text.push_str(&serde_json::to_string(line)?);
            text.push('\n');
        }
        dualpose_io::write_atomically(path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            lines,
            file,
        })
    }

    /// Appends a line.
    pub fn push(&mut self, line: LogLine) -> Result<()> {
        writeln!(self.file, "{}", serde_json::to_string(&line)?)
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.lines.push(line);
        Ok(())
    }

    /// The lines so far.
    pub fn lines(&self) -> &[LogLine] {
        &self.lines
    }
}

/// Loss curves (and validation loss) of a log as a PNG.
pub fn plot_log(lines: &[LogLine], path: &Path) -> Result<()> {
    use dualpose_plot::{Chart, Figure, Series};
    let series = |f: &dyn Fn(&LogLine) -> Option<f64>| -> Vec<(f64, f64)> {
        lines
            .iter()
            .filter_map(|l| {
                f(l).filter(|v| v.is_finite() && *v > 0.0)
                    .map(|v| (l.step as f64, v))
            })
            .collect()
    };
    let mut losses = Chart::new("training loss", "step", "loss")
        .with_log_y()
        .with_series(Series::new("total", series(&|l| Some(l.loss))).styled([0, 0, 0], 2))
        .with_series(Series::new("explicit", series(&|l| Some(l.loss_exp))))
        .with_series(Series::new("implicit", series(&|l| Some(l.loss_im))));
    let val = series(&|l| l.val_loss);
    if !val.is_empty() {
        losses = losses.with_series(Series::new("validation", val).styled([200, 30, 30], 2));
    }
    let lr = Chart::new("learning rate", "step", "lr")
        .with_log_y()
        .with_series(Series::new("lr", series(&|l| Some(l.lr))));
    Figure::new(vec![losses, lr], 2).save_png(path)?;
    Ok(())
}

/// Plots the log of the run folder `run` to `out` (default `<run>/plots/loss.png`), also while
/// the run trains; returns the plotted lines.
pub fn plot_run(run: &Path, out: Option<&Path>) -> Result<(Vec<LogLine>, PathBuf)> {
    let log_path = run.join("log.jsonl");
    if !log_path.is_file() {
        return Err(TrainError::invalid(format!(
            "{}: no log.jsonl (not a run folder?)",
            run.display()
        )));
    }
    let lines = read_log(&log_path, usize::MAX)?;
    if lines.is_empty() {
        return Err(TrainError::invalid(format!(
            "{}: no logged step yet",
            log_path.display()
        )));
    }
    let out = out.map_or_else(|| run.join("plots").join("loss.png"), Path::to_path_buf);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    plot_log(&lines, &out)?;
    Ok((lines, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(step: usize) -> LogLine {
        LogLine {
            step,
            loss: 1.0 / step as f64,
            loss_exp: 0.5,
            loss_im: 0.05,
            lr: 1e-3,
            samples_per_s: 10.0,
            val_loss: None,
        }
    }

    #[test]
    fn a_resumed_log_keeps_its_history_and_a_malformed_one_is_an_error_not_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        let mut log = TrainLog::open(&path, 0, false).unwrap();
        for step in [2, 4, 6] {
            log.push(line(step)).unwrap();
        }
        drop(log);
        // Resumed at step 4: the lines after it are dropped, the rest kept.
        let log = TrainLog::open(&path, 4, true).unwrap();
        assert_eq!(
            log.lines().iter().map(|l| l.step).collect::<Vec<_>>(),
            [2, 4]
        );
        drop(log);
        // A damaged line: resuming fails, naming the file and line, and the file is untouched.
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("{\"step\": 6, \"loss\": tru\n");
        std::fs::write(&path, &text).unwrap();
        let err = TrainLog::open(&path, 8, true).unwrap_err().to_string();
        assert!(err.contains("log.jsonl line 3"), "{err}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
        // Unreadable bytes are an error too, not "no log".
        std::fs::write(&path, [0xff, 0xfe, b'\n']).unwrap();
        assert!(TrainLog::open(&path, 8, true).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), [0xff, 0xfe, b'\n']);
        // A missing log on resume is an empty one.
        std::fs::remove_file(&path).unwrap();
        assert!(TrainLog::open(&path, 8, true).unwrap().lines().is_empty());
    }

    #[test]
    fn plots_are_written_for_runs_with_logged_steps() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = TrainLog::open(&dir.path().join("log.jsonl"), 0, false).unwrap();
        let err = plot_run(dir.path(), None).unwrap_err().to_string();
        assert!(err.contains("no logged step"), "{err}");
        log.push(line(1)).unwrap();
        log.push(LogLine {
            val_loss: Some(0.7),
            ..line(2)
        })
        .unwrap();
        let (lines, out) = plot_run(dir.path(), None).unwrap();
        assert_eq!(lines.len(), 2);
        assert!(out.ends_with("plots/loss.png") && out.is_file());
        let other = tempfile::tempdir().unwrap();
        assert!(plot_run(other.path(), None).is_err());
    }
}
