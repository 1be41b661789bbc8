//! The report of `dualpose metrics`: a text table, a JSON document and the mAP curves, and the
//! one pipeline from a folder of result pickles to them ([`score_results_dir`],
//! [`ScoredFolder::write`]) that `dualpose metrics` and the evaluators share.

use std::fmt::Write as _;
use std::path::Path;

use dualpose_plot::{Chart, Figure, Series};
use serde::Serialize;

use crate::EvalError;
use crate::nocs::{ClassAps, EvalOptions, NocsEvaluator, NocsMetrics};
use crate::results::{FrameResult, load_results_dir};
use dualpose_geometry::datasets::nocs::class_name;

/// A folder of result pickles, scored.
#[derive(Debug)]
pub struct ScoredFolder {
    /// The frames read.
    pub frames: usize,
    /// The files that could not be read (with `skip_bad`).
    pub bad: Vec<EvalError>,
    /// The metrics.
    pub metrics: NocsMetrics,
    /// Their report.
    pub report: Report,
}

/// Reads every result pickle under `dir` (listing the unreadable ones instead of failing with
/// `skip_bad`) and scores them with `options`; a folder with no readable file is an error
/// naming it.
pub fn score_results_dir(
    dir: &Path,
    options: EvalOptions,
    skip_bad: bool,
) -> Result<ScoredFolder, EvalError> {
    let (frames, bad) = load_results_dir(dir, skip_bad)?;
    score_loaded(dir, &frames, bad, options)
}

/// [`score_results_dir`] on the frames already read from `dir` (with the files that could not
/// be read, `bad`): to score one folder several ways without reading it again.
pub fn score_loaded(
    dir: &Path,
    frames: &[FrameResult],
    bad: Vec<EvalError>,
    options: EvalOptions,
) -> Result<ScoredFolder, EvalError> {
    if frames.is_empty() {
        return Err(EvalError::Content {
            path: dir.display().to_string(),
            message: "no readable result files".into(),
        });
    }
    let (metrics, report) = score_frames(frames, options);
    Ok(ScoredFolder {
        frames: frames.len(),
        bad,
        metrics,
        report,
    })
}

/// Scores result frames (read from files or built in memory) with `options`: the metrics and
/// their report.
pub fn score_frames(frames: &[FrameResult], options: EvalOptions) -> (NocsMetrics, Report) {
    let mut evaluator = NocsEvaluator::new(options);
    for frame in frames {
        evaluator.add(frame);
    }
    let metrics = evaluator.finish();
    let report = Report::new(&metrics);
    (metrics, report)
}

impl ScoredFolder {
    /// Writes the JSON report to `json` and the mAP curves to `curves` (each when given).
    pub fn write(&self, json: Option<&Path>, curves: Option<&Path>) -> Result<(), EvalError> {
        if let Some(json) = json {
            dualpose_io::write_atomically(json, self.report.to_json().as_bytes()).map_err(
                |source| EvalError::Io {
                    path: json.display().to_string(),
                    source,
                },
            )?;
        }
        match curves {
            Some(curves) => write_curves_png(&self.metrics, curves),
            None => Ok(()),
        }
    }
}

/// The NOCS metrics, in percent (`null` in JSON where undefined).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NocsSummary {
    /// mAP at 3D IoU > 0.25.
    pub iou25: f64,
    /// mAP at 3D IoU > 0.50.
    pub iou50: f64,
    /// mAP at 3D IoU > 0.75.
    pub iou75: f64,
    /// 5 degrees, 2 cm.
    #[serde(rename = "5deg2cm")]
    pub deg5_cm2: f64,
    /// 5 degrees, 5 cm.
    #[serde(rename = "5deg5cm")]
    pub deg5_cm5: f64,
    /// 10 degrees, 2 cm.
    #[serde(rename = "10deg2cm")]
    pub deg10_cm2: f64,
    /// 10 degrees, 5 cm.
    #[serde(rename = "10deg5cm")]
    pub deg10_cm5: f64,
}

/// DualPoseNet's combined metric cells, in percent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CombinedSummary {
    /// IoU 75, 5 degrees, 5 % translation.
    pub iou75_5deg_5pct: f64,
    /// IoU 75, 10 degrees, 5 %.
    pub iou75_10deg_5pct: f64,
    /// IoU 75, 5 degrees, 10 %.
    pub iou75_5deg_10pct: f64,
    /// IoU 50, 5 degrees, 20 %.
    pub iou50_5deg_20pct: f64,
    /// IoU 50, 10 degrees, 10 %.
    pub iou50_10deg_10pct: f64,
    /// IoU 50, 10 degrees, 20 %.
    pub iou50_10deg_20pct: f64,
}

/// One class's row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassSummary {
    /// NOCS metrics.
    pub nocs: NocsSummary,
    /// Combined metric.
    pub combined: CombinedSummary,
    /// GT objects of the class.
    pub num_gt: usize,
    /// Predictions of the class.
    pub num_pred: usize,
}

/// Mean mAP curves (percent) against each threshold, as the reference evaluators plot them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Curves {
    /// IoU thresholds.
    pub iou_thresholds: Vec<f64>,
    /// mAP per IoU threshold.
    pub map_vs_iou: Vec<f64>,
    /// Degree thresholds (0..60).
    pub degrees: Vec<f64>,
    /// mAP per degree threshold, translation unconstrained (100 cm).
    pub map_vs_degrees: Vec<f64>,
    /// Shift thresholds in cm (0..10).
    pub shifts_cm: Vec<f64>,
    /// mAP per shift threshold, rotation unconstrained (360 degrees).
    pub map_vs_shift: Vec<f64>,
}

/// The machine-readable report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// `legacy` or `fixed`.
    pub iou_mode: String,
    /// Images evaluated.
    pub num_images: usize,
    /// The evaluated classes, in id order.
    pub classes: Vec<String>,
    /// Mean NOCS metrics over the six classes.
    pub nocs: NocsSummary,
    /// Mean combined metric.
    pub combined: CombinedSummary,
    /// Per class, in id order.
    pub per_class: PerClass,
    /// Mean curves.
    pub curves: Curves,
}

/// Per-class summaries with the class names as keys.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PerClass {
    /// Class 1.
    pub bottle: ClassSummary,
    /// Class 2.
    pub bowl: ClassSummary,
    /// Class 3.
    pub camera: ClassSummary,
    /// Class 4.
    pub can: ClassSummary,
    /// Class 5.
    pub laptop: ClassSummary,
    /// Class 6.
    pub mug: ClassSummary,
}

fn pct(v: Option<f64>) -> f64 {
    v.map_or(f64::NAN, |x| 100.0 * x)
}

fn summarise(metrics: &NocsMetrics, aps: &ClassAps) -> ClassSummary {
    let nocs = NocsSummary {
        iou25: pct(metrics.iou_at(aps, 0.25)),
        iou50: pct(metrics.iou_at(aps, 0.5)),
        iou75: pct(metrics.iou_at(aps, 0.75)),
        deg5_cm2: pct(metrics.pose_at(aps, 5.0, 2.0)),
        deg5_cm5: pct(metrics.pose_at(aps, 5.0, 5.0)),
        deg10_cm2: pct(metrics.pose_at(aps, 10.0, 2.0)),
        deg10_cm5: pct(metrics.pose_at(aps, 10.0, 5.0)),
    };
    let combined = CombinedSummary {
        iou75_5deg_5pct: pct(metrics.combined_at(aps, 0.75, 5.0, 0.05)),
        iou75_10deg_5pct: pct(metrics.combined_at(aps, 0.75, 10.0, 0.05)),
        iou75_5deg_10pct: pct(metrics.combined_at(aps, 0.75, 5.0, 0.10)),
        iou50_5deg_20pct: pct(metrics.combined_at(aps, 0.5, 5.0, 0.20)),
        iou50_10deg_10pct: pct(metrics.combined_at(aps, 0.5, 10.0, 0.10)),
        iou50_10deg_20pct: pct(metrics.combined_at(aps, 0.5, 10.0, 0.20)),
    };
    ClassSummary {
        nocs,
        combined,
        num_gt: aps.num_gt,
        num_pred: aps.num_pred,
    }
}

/// (thresholds, curve) pairs of one class: IoU, degrees at the widest shift, shifts at 360 deg.
type CurveSet = [(Vec<f64>, Vec<f64>); 3];

fn curves_of(metrics: &NocsMetrics, aps: &ClassAps) -> CurveSet {
    let t = &metrics.options.thresholds;
    let last_shift = t.shifts_cm.len() - 1;
    let last_degree = t.degrees.len() - 1;
    // The appended 360 deg / 100 cm entries are the "unconstrained" ends, not curve points.
    let degrees: Vec<f64> = t.degrees[..last_degree].to_vec();
    let shifts: Vec<f64> = t.shifts_cm[..last_shift].to_vec();
    [
        (t.iou.clone(), aps.iou.iter().map(|v| 100.0 * v).collect()),
        (
            degrees.clone(),
            (0..degrees.len())
                .map(|d| 100.0 * aps.pose[d][last_shift])
                .collect(),
        ),
        (
            shifts.clone(),
            (0..shifts.len())
                .map(|s| 100.0 * aps.pose[last_degree][s])
                .collect(),
        ),
    ]
}

impl Report {
    /// Builds the report from computed metrics.
    pub fn new(metrics: &NocsMetrics) -> Self {
        let by_id = |id: i64| {
            metrics
                .per_class
                .iter()
                .find(|(i, _)| *i == id)
                .map(|(_, a)| summarise(metrics, a))
                .unwrap_or_else(|| summarise(metrics, &metrics.mean))
        };
        let [iou, degrees, shifts] = curves_of(metrics, &metrics.mean);
        Self {
            iou_mode: metrics.options.iou_mode.to_string(),
            num_images: metrics.num_images,
            classes: metrics
                .per_class
                .iter()
                .filter_map(|(id, _)| class_name(*id))
                .map(str::to_string)
                .collect(),
            nocs: summarise(metrics, &metrics.mean).nocs,
            combined: summarise(metrics, &metrics.mean).combined,
            per_class: PerClass {
                bottle: by_id(1),
                bowl: by_id(2),
                camera: by_id(3),
                can: by_id(4),
                laptop: by_id(5),
                mug: by_id(6),
            },
            curves: Curves {
                iou_thresholds: iou.0,
                map_vs_iou: iou.1,
                degrees: degrees.0,
                map_vs_degrees: degrees.1,
                shifts_cm: shifts.0,
                map_vs_shift: shifts.1,
            },
        }
    }

    /// The classes' rows, named by the catalogue (class ids 1 to 6 in order).
    fn rows(&self) -> Vec<(&'static str, &ClassSummary)> {
        let p = &self.per_class;
        let summaries = [&p.bottle, &p.bowl, &p.camera, &p.can, &p.laptop, &p.mug];
        dualpose_geometry::datasets::nocs::CLASS_NAMES[1..]
            .iter()
            .copied()
            .zip(summaries)
            .collect()
    }

    /// The human-readable tables (percent, `nan` where undefined).
    pub fn table(&self) -> String {
        let mut out = String::new();
        let f = |v: f64| {
            if v.is_nan() {
                "nan".to_string()
            } else {
                format!("{v:.1}")
            }
        };
        let _ = writeln!(out, "{} images, 3D IoU: {}", self.num_images, self.iou_mode);
        let _ = writeln!(out, "\nNOCS metrics (mAP, %)");
        let _ = writeln!(
            out,
            "{:<8} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7}",
            "class",
            "#gt",
            "#pred",
            "IoU25",
            "IoU50",
            "IoU75",
            "5d2cm",
            "5d5cm",
            "10d2cm",
            "10d5cm"
        );
        let nocs_row = |out: &mut String, name: &str, n: &NocsSummary, gt: usize, pred: usize| {
            let _ = writeln!(
                out,
                "{:<8} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7}",
                name,
                gt,
                pred,
                f(n.iou25),
                f(n.iou50),
                f(n.iou75),
                f(n.deg5_cm2),
                f(n.deg5_cm5),
                f(n.deg10_cm2),
                f(n.deg10_cm5)
            );
        };
        for (name, row) in self.rows() {
            nocs_row(&mut out, name, &row.nocs, row.num_gt, row.num_pred);
        }
        let (gt, pred) = self
            .rows()
            .iter()
            .fold((0, 0), |(g, p), (_, r)| (g + r.num_gt, p + r.num_pred));
        nocs_row(&mut out, "mean", &self.nocs, gt, pred);

        let _ = writeln!(
            out,
            "\nCombined metric (DualPoseNet: IoU, rotation, translation relative to the GT scale; mAP, %)"
        );
        let _ = writeln!(
            out,
            "{:<8} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11}",
            "class", "75/5d/5%", "75/10d/5%", "75/5d/10%", "50/5d/20%", "50/10d/10%", "50/10d/20%"
        );
        let combined_row = |out: &mut String, name: &str, c: &CombinedSummary| {
            let _ = writeln!(
                out,
                "{:<8} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11}",
                name,
                f(c.iou75_5deg_5pct),
                f(c.iou75_10deg_5pct),
                f(c.iou75_5deg_10pct),
                f(c.iou50_5deg_20pct),
                f(c.iou50_10deg_10pct),
                f(c.iou50_10deg_20pct)
            );
        };
        for (name, row) in self.rows() {
            combined_row(&mut out, name, &row.combined);
        }
        combined_row(&mut out, "mean", &self.combined);
        out
    }

    /// The JSON document (pretty-printed; NaN becomes `null`).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

/// Writes the three mAP curves (IoU, degrees, cm) per class and their mean as one PNG.
pub fn write_curves_png(metrics: &NocsMetrics, path: &Path) -> Result<(), EvalError> {
    let titles = [
        ("3D IoU", "IoU threshold", "mAP (%)"),
        ("Rotation", "rotation threshold (deg)", "mAP (%)"),
        ("Translation", "translation threshold (cm)", "mAP (%)"),
    ];
    let mut charts: Vec<Chart> = titles
        .iter()
        .map(|(t, x, y)| Chart::new(*t, *x, *y).with_y_range(0.0, 100.0))
        .collect();
    for (id, aps) in &metrics.per_class {
        let name = class_name(*id).unwrap_or("?");
        for (chart, (x, y)) in charts.iter_mut().zip(curves_of(metrics, aps)) {
            chart
                .series
                .push(Series::new(name, x.into_iter().zip(y).collect()));
        }
    }
    for (chart, (x, y)) in charts.iter_mut().zip(curves_of(metrics, &metrics.mean)) {
        chart
            .series
            .push(Series::new("mean", x.into_iter().zip(y).collect()).styled([0, 0, 0], 3));
    }
    Figure::new(charts, 3).save_png(path)?;
    Ok(())
}
