//! The training log `log.jsonl` (one JSON object per logged step) and its loss plots.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Context, Result, TrainError};

/// One line of `log.jsonl`: `step`, `loss`, the stage's own loss terms by name, `lr`,
/// `samples_per_s` and, when validation ran, `val_loss`.
///
/// The first stage's terms are `loss_exp` and `loss_im` (the explicit and implicit terms), so
/// its lines read as before terms were named; the second stage's are `add_1` … `add_K` (the
/// ADD of each iteration, in units of the box diagonal). Logs written before the second stage
/// named its terms hold `loss_exp` / `loss_im` there too, and read and plot as they are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Steps completed.
    pub step: usize,
    /// Total loss of the step's batch.
    pub loss: f64,
    /// The stage's loss terms, in the stage's order.
    #[serde(flatten)]
    pub terms: Terms,
    /// Learning rate used.
    pub lr: f64,
    /// Training throughput since the previous line.
    pub samples_per_s: f64,
    /// Validation loss when validation ran at this step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_loss: Option<f64>,
}

impl LogLine {
    /// The value of the term `name`, if the line has it.
    pub fn term(&self, name: &str) -> Option<f64> {
        self.terms.get(name)
    }
}

/// Named loss terms in a fixed order, written as JSON keys of the log line.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Terms(pub Vec<(String, f64)>);

impl Terms {
    /// The terms `names` with `values` (zipped; the shorter decides).
    pub fn new(names: &[String], values: &[f64]) -> Self {
        Self(names.iter().cloned().zip(values.iter().copied()).collect())
    }

    /// The value of `name`.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.0.iter().find(|(n, _)| n == name).map(|&(_, v)| v)
    }

    /// The names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(|(n, _)| n.as_str())
    }
}

impl Serialize for Terms {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (name, value) in &self.0 {
            map.serialize_entry(name, value)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Terms {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Terms;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("loss terms: names with numbers")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<Terms, A::Error> {
                let mut terms = Vec::new();
                while let Some((name, value)) = map.next_entry::<String, f64>()? {
                    terms.push((name, value));
                }
                Ok(Terms(terms))
            }
        }
        d.deserialize_map(Visit)
    }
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
pub(crate) struct TrainLog {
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

/// The legend of a term: the first stage's two terms by what they are, others by their name.
fn term_label(name: &str) -> &str {
    match name {
        "loss_exp" => "explicit",
        "loss_im" => "implicit",
        other => other,
    }
}

/// The term names of a log, in the order they first appear.
pub fn term_names(lines: &[LogLine]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for line in lines {
        for name in line.terms.names() {
            if !names.iter().any(|n| n == name) {
                names.push(name.to_string());
            }
        }
    }
    names
}

/// The points `(step, value)` of a log that are finite and positive (the axis is logarithmic).
fn points(lines: &[LogLine], value: impl Fn(&LogLine) -> Option<f64>) -> Vec<(f64, f64)> {
    lines
        .iter()
        .filter_map(|l| {
            value(l)
                .filter(|v| v.is_finite() && *v > 0.0)
                .map(|v| (l.step as f64, v))
        })
        .collect()
}

/// The series of the loss chart, as `(legend, points)`: the total, every named term (in the
/// order they first appear) and, when any step has one, the validation loss.
pub(crate) fn loss_series(lines: &[LogLine]) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut series = vec![("total".to_string(), points(lines, |l| Some(l.loss)))];
    for name in term_names(lines) {
        series.push((
            term_label(&name).to_string(),
            points(lines, |l| l.term(&name)),
        ));
    }
    let val = points(lines, |l| l.val_loss);
    if !val.is_empty() {
        series.push(("validation".to_string(), val));
    }
    series
}

/// Loss curves ([`loss_series`]) and the learning rate of a log, as a PNG.
pub(crate) fn plot_log(lines: &[LogLine], path: &Path) -> Result<()> {
    use dualpose_plot::{Chart, Figure, Series};
    let mut losses = Chart::new("training loss", "step", "loss").with_log_y();
    for (label, points) in loss_series(lines) {
        let series = Series::new(&label, points);
        losses = losses.with_series(match label.as_str() {
            "total" => series.styled([0, 0, 0], 2),
            "validation" => series.styled([200, 30, 30], 2),
            _ => series,
        });
    }
    let lr = Chart::new("learning rate", "step", "lr")
        .with_log_y()
        .with_series(Series::new("lr", points(lines, |l| Some(l.lr))));
    Figure::new(vec![losses, lr], 2).save_png(path)?;
    Ok(())
}

/// Plots the logs of the run folder `run`, also while it trains: its own (to `out`, default
/// `<run>/plots/loss.png`) and every stage folder's that has logged a step (DualPoseNet's
/// second stage in `iterative/`, VI-Net's translation and size in `ts/`: to
/// `<run>/<stage>/plots/loss.png`, or `out` with `-<stage>` before the extension), by folder
/// name. Returns each plotted log with its file.
pub fn plot_run(run: &Path, out: Option<&Path>) -> Result<Vec<(Vec<LogLine>, PathBuf)>> {
    let log_path = run.join("log.jsonl");
    if !log_path.is_file() {
        return Err(TrainError::not_found(
            &log_path,
            format!("{}: no log.jsonl (not a run folder?)", run.display()),
        ));
    }
    let mut plotted = vec![plot_file(&log_path, out, &run.join("plots"))?];
    for (name, stage) in stage_folders(run)? {
        let stage_log = stage.join("log.jsonl");
        if read_log(&stage_log, usize::MAX)?.is_empty() {
            continue;
        }
        let out = out.map(|o| {
            let stem = o
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
            o.with_file_name(format!("{stem}-{name}.png"))
        });
        plotted.push(plot_file(&stage_log, out.as_deref(), &stage.join("plots"))?);
    }
    Ok(plotted)
}

/// The run folder's stage folders (its subfolders with a `log.jsonl`: `iterative/`, `ts/`, or
/// any stage's), by name.
fn stage_folders(run: &Path) -> Result<Vec<(String, PathBuf)>> {
    let entries = std::fs::read_dir(run).with_context(|| format!("reading {}", run.display()))?;
    let mut folders = Vec::new();
    for entry in entries {
        let path = entry
            .with_context(|| format!("reading {}", run.display()))?
            .path();
        if path.join("log.jsonl").is_file()
            && let Some(name) = path.file_name().and_then(|n| n.to_str())
        {
            folders.push((name.to_string(), path.clone()));
        }
    }
    folders.sort();
    Ok(folders)
}

/// Plots the log `log_path` to `out` (default `<plots>/loss.png`).
fn plot_file(log_path: &Path, out: Option<&Path>, plots: &Path) -> Result<(Vec<LogLine>, PathBuf)> {
    let lines = read_log(log_path, usize::MAX)?;
    if lines.is_empty() {
        return Err(TrainError::invalid(format!(
            "{}: no logged step yet",
            log_path.display()
        )));
    }
    let out = out.map_or_else(|| plots.join("loss.png"), Path::to_path_buf);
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

    #[test]
    fn plotting_a_folder_without_a_log_names_the_missing_file() {
        let dir = tempfile::tempdir().expect("temp");
        let err = plot_run(dir.path(), None).expect_err("no log");
        assert!(
            matches!(&err, TrainError::NotFound { path, message }
                if path == &dir.path().join("log.jsonl") && message.contains("no log.jsonl")),
            "{err:?}"
        );
    }

    fn line(step: usize) -> LogLine {
        LogLine {
            step,
            loss: 1.0 / step as f64,
            terms: Terms::new(&["loss_exp".into(), "loss_im".into()], &[0.5, 0.05]),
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
        let plotted = plot_run(dir.path(), None).unwrap();
        let (lines, out) = &plotted[0];
        assert_eq!((plotted.len(), lines.len()), (1, 2));
        assert!(out.ends_with("plots/loss.png") && out.is_file());
        let other = tempfile::tempdir().unwrap();
        assert!(plot_run(other.path(), None).is_err());
        // The chart holds what the log says.
        let series = loss_series(lines);
        let names: Vec<&str> = series.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["total", "explicit", "implicit", "validation"]);
        assert_eq!(series[0].1, [(1.0, 1.0), (2.0, 0.5)]);
        assert_eq!(series[1].1, [(1.0, 0.5), (2.0, 0.5)]);
        assert_eq!(series[3].1, [(2.0, 0.7)]);
        // A second stage's log plots beside the run's, with its own terms.
        let stage = crate::iterative::stage_dir(dir.path());
        std::fs::create_dir_all(&stage).unwrap();
        std::fs::write(
            stage.join("log.jsonl"),
            "{\"step\":3,\"loss\":0.2,\"add_1\":0.3,\"add_2\":0.1,\"lr\":0.001,\"samples_per_s\":9.0}\n",
        )
        .unwrap();
        let plotted = plot_run(dir.path(), None).unwrap();
        assert_eq!(plotted.len(), 2);
        assert!(plotted[1].1.ends_with("iterative/plots/loss.png") && plotted[1].1.is_file());
        let names: Vec<String> = loss_series(&plotted[1].0)
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        assert_eq!(names, ["total", "add_1", "add_2"]);
        // Any stage folder plots, by name (VI-Net's `ts/`), and to `out` with its suffix.
        let ts = dir.path().join("ts");
        std::fs::create_dir_all(&ts).unwrap();
        std::fs::write(
            ts.join("log.jsonl"),
            "{\"step\":2,\"loss\":0.2,\"loss_translation\":0.1,\"loss_size\":0.1,\"lr\":0.001,\"samples_per_s\":9.0}\n",
        )
        .unwrap();
        let out = dir.path().join("chart.png");
        let plotted = plot_run(dir.path(), Some(&out)).unwrap();
        let files: Vec<&Path> = plotted.iter().map(|(_, f)| f.as_path()).collect();
        assert_eq!(
            files,
            [
                out.as_path(),
                &dir.path().join("chart-iterative.png"),
                &dir.path().join("chart-ts.png")
            ]
        );
        assert!(files.iter().all(|f| f.is_file()));
    }

    #[test]
    fn first_stage_lines_keep_their_format_and_older_logs_still_read() {
        let first = LogLine {
            step: 2,
            loss: 0.5,
            terms: Terms::new(&["loss_exp".into(), "loss_im".into()], &[0.25, 0.025]),
            lr: 1e-3,
            samples_per_s: 10.0,
            val_loss: Some(0.75),
        };
        let text = serde_json::to_string(&first).unwrap();
        assert_eq!(
            text,
            r#"{"step":2,"loss":0.5,"loss_exp":0.25,"loss_im":0.025,"lr":0.001,"samples_per_s":10.0,"val_loss":0.75}"#
        );
        assert_eq!(serde_json::from_str::<LogLine>(&text).unwrap(), first);
        // A second-stage line of the code before terms were named: its keys become terms.
        let old = r#"{"step":7,"loss":0.2,"loss_exp":0.3,"loss_im":0.1,"lr":0.0001,"samples_per_s":850.5}"#;
        let line: LogLine = serde_json::from_str(old).unwrap();
        assert_eq!(
            (line.term("loss_exp"), line.term("loss_im")),
            (Some(0.3), Some(0.1))
        );
        assert_eq!(line.val_loss, None);
        // Term order is the line's, not alphabetical.
        let line: LogLine = serde_json::from_str(
            r#"{"step":1,"loss":1.0,"add_10":0.5,"add_2":0.25,"lr":0.1,"samples_per_s":1.0}"#,
        )
        .unwrap();
        assert_eq!(line.terms.names().collect::<Vec<_>>(), ["add_10", "add_2"]);
    }
}
