//! Instance-level scoring in the shape of the NOCS evaluator: an [`InstanceEvaluator`]
//! accumulates each object's ADD-S and ADD (ADD-S for symmetric objects) frame by frame, and
//! [`InstanceEvaluator::finish`] gives the [`InstanceReport`] per object, their mean over objects
//! and the pooled figures of every instance together (the YCB-Video toolbox's "All objects"),
//! written as `report.json` and `report.md`. [`write_summary`] puts several variants side by side
//! (`summary.md`, `summary.json`).
//!
//! The headline follows each benchmark's published tables: YCB-Video's is the pooled figure
//! (DenseFusion's and the paper's "ALL" row, `plot_accuracy_keyframe.m`), LineMOD's the mean over
//! objects (their "MEAN" row). Both are always reported.

use std::collections::BTreeMap;
use std::path::Path;

use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::similarity::Similarity;
use serde::Serialize;

use crate::EvalError;
use crate::instance::{RigidPose, accuracy_below, add, add_s, adds_auc, linemod_passes};

/// Which figures a split reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// YCB-Video: ADD-S AUC, ADD(-S) AUC and ADD-S < 2 cm, per class.
    Ycb,
    /// LineMOD: ADD(-S) below 10 % of the diameter, with both AUCs, per object.
    Linemod,
}

/// An object's model points and the centre of their tight box, which a prediction's
/// translation refers to.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectModel {
    /// The model points (metres, object frame).
    pub points: Vec<Vector3<f64>>,
    /// The centre of their axis-aligned bounding box.
    pub centre: Vector3<f64>,
}

impl ObjectModel {
    /// The model of `points` (`None` for no point).
    pub fn new(points: Vec<Vector3<f64>>) -> Option<Self> {
        let (centre, _) = dualpose_geometry::iou::tight_box(&points)?;
        Some(Self { points, centre })
    }

    /// The rigid model-to-camera pose of a prediction (whose translation is the box centre).
    pub fn rigid(&self, pose: &Similarity) -> RigidPose {
        RigidPose {
            rotation: pose.rotation,
            translation: pose.translation - pose.rotation * self.centre,
        }
    }
}

/// One scored object.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Distance {
    adds: f64,
    /// ADD, or ADD-S for a symmetric object.
    add: f64,
    /// LineMOD: below 10 % of the diameter.
    passed: bool,
    /// No pixel of the mask had depth: DenseFusion's LineMOD evaluation leaves such a frame
    /// out ("Lost detection"), where every figure here counts it as a failure.
    lost: bool,
}

impl Distance {
    /// No estimate: an infinite distance.
    const MISS: Self = Self {
        adds: f64::INFINITY,
        add: f64::INFINITY,
        passed: false,
        lost: false,
    };
}

/// What one object of a frame is scored against.
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    /// The object's (or class's) name in the report.
    pub name: &'a str,
    /// Its model.
    pub model: &'a ObjectModel,
    /// The ground-truth model-to-camera pose.
    pub gt: RigidPose,
    /// Scored with ADD-S in place of ADD.
    pub symmetric: bool,
    /// Its diameter (metres), for LineMOD's 10 % rule.
    pub diameter: Option<f64>,
}

/// Accumulates the distances of one way of estimating poses.
#[derive(Debug, Clone)]
pub struct InstanceEvaluator {
    protocol: Protocol,
    distances: BTreeMap<String, Vec<Distance>>,
}

impl InstanceEvaluator {
    /// An empty evaluator.
    pub fn new(protocol: Protocol) -> Self {
        Self {
            protocol,
            distances: BTreeMap::new(),
        }
    }

    /// Scores one object: `estimate` is the predicted pose, `None` for a miss (an infinite
    /// distance: a failure that counts in every figure).
    pub fn add(&mut self, truth: &Truth, estimate: Option<&Similarity>) {
        let distance = match estimate {
            Some(pose) => {
                let e = truth.model.rigid(pose);
                let s = add_s(&truth.model.points, &truth.gt, &e);
                let x = if truth.symmetric {
                    s
                } else {
                    add(&truth.model.points, &truth.gt, &e)
                };
                let passed = truth.diameter.is_some_and(|d| linemod_passes(x, d));
                Distance {
                    adds: s,
                    add: x,
                    passed,
                    lost: false,
                }
            }
            None => Distance::MISS,
        };
        self.push(truth, distance);
    }

    /// Scores an object whose mask has no pixel with depth: a miss in every figure, and left
    /// out of LineMOD's `accuracy_densefusion`.
    pub fn add_lost(&mut self, truth: &Truth) {
        self.push(
            truth,
            Distance {
                lost: true,
                ..Distance::MISS
            },
        );
    }

    fn push(&mut self, truth: &Truth, distance: Distance) {
        self.distances
            .entry(truth.name.to_string())
            .or_default()
            .push(distance);
    }

    /// The figures per object, their mean over objects and the pooled figures of every
    /// instance together.
    pub fn finish(&self) -> InstanceReport {
        let mut objects = BTreeMap::new();
        let mut all = Vec::new();
        for (name, d) in &self.distances {
            objects.insert(name.clone(), self.figures(d));
            all.extend(d.iter().copied());
        }
        let mean_of = |f: &dyn Fn(&ClassResult) -> f64| {
            objects.values().map(f).sum::<f64>() / objects.len().max(1) as f64
        };
        let linemod = self.protocol == Protocol::Linemod;
        let mean = ClassResult {
            instances: all.len(),
            failed: all.iter().filter(|x| !x.adds.is_finite()).count(),
            adds_auc: mean_of(&|c| c.adds_auc),
            add_auc: mean_of(&|c| c.add_auc),
            below_2cm: mean_of(&|c| c.below_2cm),
            accuracy: linemod.then(|| mean_of(&|c| c.accuracy.unwrap_or(0.0))),
            lost: objects.values().map(|c| c.lost).sum(),
            accuracy_densefusion: linemod
                .then(|| mean_of(&|c| c.accuracy_densefusion.unwrap_or(0.0))),
        };
        InstanceReport {
            protocol: self.protocol,
            pooled: self.figures(&all),
            objects,
            mean,
        }
    }

    fn figures(&self, d: &[Distance]) -> ClassResult {
        let adds: Vec<f64> = d.iter().map(|x| x.adds).collect();
        let addx: Vec<f64> = d.iter().map(|x| x.add).collect();
        let linemod = self.protocol == Protocol::Linemod;
        ClassResult {
            instances: d.len(),
            failed: d.iter().filter(|x| !x.adds.is_finite()).count(),
            adds_auc: 100.0 * adds_auc(&adds, 0.1),
            add_auc: 100.0 * adds_auc(&addx, 0.1),
            below_2cm: 100.0 * accuracy_below(&adds, 0.02),
            accuracy: linemod.then(|| {
                100.0 * d.iter().filter(|x| x.passed).count() as f64 / d.len().max(1) as f64
            }),
            lost: d.iter().filter(|x| x.lost).count(),
            accuracy_densefusion: linemod.then(|| {
                let counted = d.iter().filter(|x| !x.lost).count();
                100.0 * d.iter().filter(|x| x.passed).count() as f64 / counted.max(1) as f64
            }),
        }
    }
}

/// The figures of one object (or of the mean), in percent.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ClassResult {
    /// Objects scored.
    pub instances: usize,
    /// Of them, missed (no estimate).
    pub failed: usize,
    /// ADD-S AUC up to 10 cm.
    pub adds_auc: f64,
    /// ADD(-S) AUC up to 10 cm.
    pub add_auc: f64,
    /// ADD-S below 2 cm.
    pub below_2cm: f64,
    /// LineMOD: ADD(-S) below 10 % of the diameter.
    pub accuracy: Option<f64>,
    /// Of the objects, those whose mask had no pixel with depth (failures here).
    pub lost: usize,
    /// LineMOD: `accuracy` counted as DenseFusion's `eval_linemod.py` counts it, leaving the
    /// `lost` frames out of the denominator.
    pub accuracy_densefusion: Option<f64>,
}

/// The report of one variant: per object, the mean over objects and the pooled figures.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceReport {
    /// Which figures it shows.
    pub protocol: Protocol,
    /// Per object (by name).
    pub objects: BTreeMap<String, ClassResult>,
    /// The mean over objects (LineMOD's headline): each object's figure weighs the same.
    pub mean: ClassResult,
    /// Every instance together (YCB-Video's headline, the toolbox's "All objects"): each
    /// instance weighs the same.
    pub pooled: ClassResult,
}

/// The key of the mean over objects in `report.json`, beside the objects' names.
pub const MEAN_KEY: &str = "mean";
/// The key of the pooled figures in `report.json` and `summary.json`.
pub const POOLED_KEY: &str = "all";

impl InstanceReport {
    /// The headline figures of the protocol: pooled for YCB-Video, the mean for LineMOD.
    pub fn headline(&self) -> &ClassResult {
        match self.protocol {
            Protocol::Ycb => &self.pooled,
            Protocol::Linemod => &self.mean,
        }
    }

    /// The per-object, mean and pooled figures by key, as `report.json` holds them.
    pub fn rows(&self) -> BTreeMap<&str, &ClassResult> {
        let mut rows: BTreeMap<&str, &ClassResult> =
            self.objects.iter().map(|(k, v)| (k.as_str(), v)).collect();
        rows.insert(MEAN_KEY, &self.mean);
        rows.insert(POOLED_KEY, &self.pooled);
        rows
    }

    /// The Markdown table: the objects, then the mean over objects, then all instances pooled.
    pub fn table(&self) -> String {
        let mut table = format!("{}\n", self.protocol.header("object"));
        let rows = self.objects.iter().map(|(k, v)| (k.as_str(), v)).chain([
            ("mean over objects", &self.mean),
            ("all instances", &self.pooled),
        ]);
        for (name, r) in rows {
            table.push_str(&self.protocol.row(name, r));
        }
        table
    }

    /// `report.json` (per object, `mean` and `all`) and `report.md` (the table under `title`)
    /// in `dir`.
    pub fn write(&self, dir: &Path, title: &str) -> Result<(), EvalError> {
        let json = serde_json::to_string_pretty(&self.rows()).map_err(|e| EvalError::Content {
            path: dir.display().to_string(),
            message: e.to_string(),
        })?;
        write_file(&dir.join("report.json"), json.as_bytes())?;
        let md = format!("# {title}\n\n{}", self.table());
        write_file(&dir.join("report.md"), md.as_bytes())
    }
}

impl Protocol {
    /// The table's header and rule, with `first` as the first column's name.
    fn header(self, first: &str) -> String {
        let figures = match self {
            Protocol::Linemod => {
                "ADD(-S) < 0.1 d (%) | the same, lost frames left out (DenseFusion's count) | ADD-S AUC | ADD(-S) AUC"
            }
            Protocol::Ycb => "ADD-S AUC | ADD(-S) AUC | ADD-S < 2 cm (%)",
        };
        let rule = "|---".repeat(figures.split('|').count() + 2);
        format!("| {first} | instances | {figures} |\n{rule}|")
    }

    /// The figures of a row, in the table's order.
    fn figures(self, r: &ClassResult) -> Vec<f64> {
        match self {
            Protocol::Linemod => vec![
                r.accuracy.unwrap_or(0.0),
                r.accuracy_densefusion.unwrap_or(0.0),
                r.adds_auc,
                r.add_auc,
            ],
            Protocol::Ycb => vec![r.adds_auc, r.add_auc, r.below_2cm],
        }
    }

    /// A table row: the name, the instances and the figures.
    fn row(self, name: &str, r: &ClassResult) -> String {
        let cells: Vec<String> = self.figures(r).iter().map(|v| format!("{v:.1}")).collect();
        format!("| {name} | {} | {} |\n", r.instances, cells.join(" | "))
    }

    /// Which aggregate is the headline, in words.
    fn headline_name(self) -> &'static str {
        match self {
            Protocol::Ycb => "all instances pooled (the YCB-Video toolbox's \"All objects\")",
            Protocol::Linemod => "the mean over objects",
        }
    }
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    dualpose_io::write_atomically(path, bytes).map_err(|source| EvalError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// One variant's figures, a row of `summary.json`: the mean over objects flattened into the
/// row (as before the pooled figures existed) and the pooled figures under `all`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VariantRow {
    /// The variant's name.
    pub variant: String,
    /// Its mean over objects.
    #[serde(flatten)]
    pub mean: ClassResult,
    /// Every instance together.
    #[serde(rename = "all")]
    pub pooled: ClassResult,
}

/// Picks one aggregate (the mean or the pooled figures) of a report.
type Aggregate = fn(&InstanceReport) -> &ClassResult;

/// `summary.md` (the variants side by side: the headline aggregate's table first, then the
/// other's) and `summary.json` in `out`; returns the Markdown.
pub fn write_summary(out: &Path, reports: &[(&str, &InstanceReport)]) -> Result<String, EvalError> {
    let protocol = reports.first().map_or(Protocol::Ycb, |(_, r)| r.protocol);
    let aggregates: [(&str, Aggregate); 2] = match protocol {
        Protocol::Ycb => [
            ("all instances pooled", |r| &r.pooled),
            ("mean over objects", |r| &r.mean),
        ],
        Protocol::Linemod => [
            ("mean over objects", |r| &r.mean),
            ("all instances pooled", |r| &r.pooled),
        ],
    };
    let mut table = format!("Headline: {}.\n", protocol.headline_name());
    for (title, pick) in aggregates {
        table.push_str(&format!("\n{title}:\n\n{}\n", protocol.header("variant")));
        for (name, report) in reports {
            let r = pick(report);
            table.push_str(&protocol.row(name, r));
        }
    }
    let rows: Vec<VariantRow> = reports
        .iter()
        .map(|(name, report)| VariantRow {
            variant: name.to_string(),
            mean: report.mean.clone(),
            pooled: report.pooled.clone(),
        })
        .collect();
    write_file(&out.join("summary.md"), table.as_bytes())?;
    let json = serde_json::to_string_pretty(&rows).map_err(|e| EvalError::Content {
        path: out.display().to_string(),
        message: e.to_string(),
    })?;
    write_file(&out.join("summary.json"), json.as_bytes())?;
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualpose_geometry::nalgebra::Matrix3;

    fn cube() -> ObjectModel {
        let mut points = Vec::new();
        for x in [0.0, 0.1] {
            for y in [0.0, 0.1] {
                for z in [0.0, 0.2] {
                    points.push(Vector3::new(x, y, z));
                }
            }
        }
        ObjectModel::new(points).expect("points")
    }

    fn at(translation: Vector3<f64>) -> Similarity {
        Similarity {
            scale: 1.0,
            rotation: Matrix3::identity(),
            translation,
        }
    }

    /// The cube, not symmetric, 1 m in front of the camera.
    fn cube_at_one_metre(model: &ObjectModel, diameter: Option<f64>) -> Truth<'_> {
        Truth {
            name: "cube",
            model,
            gt: model.rigid(&at(Vector3::new(0.0, 0.0, 1.0))),
            symmetric: false,
            diameter,
        }
    }

    #[test]
    fn distances_accumulate_per_object_into_figures_and_a_mean() {
        let model = cube();
        assert_eq!(model.centre, Vector3::new(0.05, 0.05, 0.1));
        let truth = cube_at_one_metre(&model, Some(0.1));
        let mut evaluator = InstanceEvaluator::new(Protocol::Linemod);
        evaluator.add(&truth, Some(&at(Vector3::new(0.0, 0.0, 1.0))));
        evaluator.add(&truth, Some(&at(Vector3::new(0.005, 0.0, 1.0))));
        evaluator.add(&truth, Some(&at(Vector3::new(0.05, 0.0, 1.0))));
        evaluator.add(&truth, None);
        let other = Truth {
            name: "other",
            ..truth
        };
        evaluator.add(&other, Some(&at(Vector3::new(0.0, 0.0, 1.0))));
        let report = evaluator.finish();
        let cube = &report.objects["cube"];
        assert_eq!((cube.instances, cube.failed), (4, 1));
        // 0 and 5 mm pass the 10 mm rule; 5 cm and the miss do not.
        assert_eq!(cube.accuracy, Some(50.0));
        assert_eq!(report.objects["other"].accuracy, Some(100.0));
        let mean = &report.mean;
        assert_eq!((mean.instances, mean.failed), (5, 1));
        assert_eq!(
            mean.accuracy,
            Some(75.0),
            "the mean over objects, not instances"
        );
        assert_eq!(report.pooled.accuracy, Some(60.0), "3 of the 5 instances");
        assert_eq!(report.headline(), &report.mean, "LineMOD's headline");
        let table = report.table();
        assert!(table.contains("| cube | 4 | 50.0 |"), "{table}");
        assert!(table.contains("ADD(-S) AUC |\n"), "{table}");
        assert!(table.contains("| all instances | 5 | 60.0 |"), "{table}");
        let dir =
            std::env::temp_dir().join(format!("dualpose-instance-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("folder");
        report.write(&dir, "explicit").expect("report");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("json"))
                .expect("parse");
        assert_eq!(json["mean"]["accuracy"], 75.0);
        assert_eq!(json["all"]["accuracy"], 60.0);
        assert_eq!(json["cube"]["instances"], 4);
        let summary =
            write_summary(&dir, &[("explicit", &report), ("iterative", &report)]).expect("summary");
        assert!(
            summary.starts_with("Headline: the mean over objects."),
            "{summary}"
        );
        assert!(summary.contains("| iterative | 5 | 75.0 |"), "{summary}");
        assert!(summary.contains("| iterative | 5 | 60.0 |"), "{summary}");
        let rows: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("json"))
                .expect("parse");
        assert_eq!(rows[1]["variant"], "iterative");
        assert_eq!(rows[1]["accuracy"], 75.0);
        assert_eq!(rows[1]["all"]["accuracy"], 60.0);
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The toolbox's pooled AUC by hand on five distances (ADD-S equals ADD for these pure
    /// shifts of a box with 10 cm edges): cube 0, 5 mm, 5 cm and a miss, other 0. Pooled and
    /// sorted: 0, 0, 5 mm, 5 cm, inf, so the accuracy is 0.4 up to 5 mm, 0.6 up to 5 cm and 0.8
    /// from there to 10 cm, each taken at its interval's right end: (0.005 · 0.6 + 0.045 · 0.8 +
    /// 0.05 · 0.8) / 0.1 = 0.79. The class mean is (73.75 + 100) / 2: cube (0.005 · 0.5 + 0.045 ·
    /// 0.75 + 0.05 · 0.75) / 0.1 = 0.7375, other 1.
    #[test]
    fn the_pooled_auc_weighs_every_instance_alike_and_is_ycbs_headline() {
        let model = cube();
        let truth = cube_at_one_metre(&model, None);
        let mut evaluator = InstanceEvaluator::new(Protocol::Ycb);
        for dx in [0.0, 0.005, 0.05] {
            evaluator.add(&truth, Some(&at(Vector3::new(dx, 0.0, 1.0))));
        }
        evaluator.add(&truth, None);
        let other = Truth {
            name: "other",
            ..truth
        };
        evaluator.add(&other, Some(&at(Vector3::new(0.0, 0.0, 1.0))));
        let report = evaluator.finish();
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(close(report.pooled.adds_auc, 79.0), "{:?}", report.pooled);
        assert!(close(report.pooled.add_auc, 79.0));
        assert!(close(report.objects["cube"].adds_auc, 73.75));
        assert!(close(report.mean.adds_auc, 86.875), "{:?}", report.mean);
        assert!(close(report.pooled.below_2cm, 60.0));
        assert!(close(report.mean.below_2cm, 75.0));
        assert_eq!((report.pooled.instances, report.pooled.failed), (5, 1));
        assert_eq!(report.headline(), &report.pooled, "YCB-Video's headline");
        let dir = std::env::temp_dir().join(format!("dualpose-pooled-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("folder");
        let summary = write_summary(&dir, &[("explicit", &report)]).expect("summary");
        let pooled_at = summary.find("| explicit | 5 | 79.0 |").expect("pooled row");
        let mean_at = summary.find("| explicit | 5 | 86.9 |").expect("mean row");
        assert!(pooled_at < mean_at, "the headline table first: {summary}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_symmetric_object_is_scored_with_add_s() {
        let model = cube();
        let gt = model.rigid(&at(Vector3::new(0.0, 0.0, 1.0)));
        // A half turn about z: the box maps onto itself, so ADD-S is 0 and ADD is not.
        let turned = Similarity {
            scale: 1.0,
            rotation: dualpose_geometry::rotation::rot_z(std::f64::consts::PI),
            translation: Vector3::new(0.0, 0.0, 1.0),
        };
        let truth = |symmetric| Truth {
            name: "box",
            model: &model,
            gt,
            symmetric,
            diameter: None,
        };
        let mut plain = InstanceEvaluator::new(Protocol::Ycb);
        plain.add(&truth(false), Some(&turned));
        let mut symmetric = InstanceEvaluator::new(Protocol::Ycb);
        symmetric.add(&truth(true), Some(&turned));
        let (p, s) = (plain.finish(), symmetric.finish());
        assert!(s.objects["box"].add_auc > 99.0, "{:?}", s.objects["box"]);
        assert!(p.objects["box"].add_auc < s.objects["box"].add_auc);
        assert_eq!(p.objects["box"].accuracy, None);
    }

    /// A frame whose mask has no pixel with depth fails every figure, and DenseFusion's count
    /// leaves it out: 2 of 3 estimated frames pass, 2 of all 4.
    #[test]
    fn lost_frames_fail_and_are_left_out_of_densefusions_count() {
        let model = cube();
        let truth = cube_at_one_metre(&model, Some(0.1));
        let mut evaluator = InstanceEvaluator::new(Protocol::Linemod);
        evaluator.add(&truth, Some(&at(Vector3::new(0.0, 0.0, 1.0))));
        evaluator.add(&truth, Some(&at(Vector3::new(0.001, 0.0, 1.0))));
        evaluator.add(&truth, Some(&at(Vector3::new(0.05, 0.0, 1.0))));
        evaluator.add_lost(&truth);
        let report = evaluator.finish();
        let cube = &report.objects["cube"];
        assert_eq!((cube.instances, cube.failed, cube.lost), (4, 1, 1));
        assert_eq!(cube.accuracy, Some(50.0));
        let densefusion = cube.accuracy_densefusion.expect("LineMOD");
        assert!((densefusion - 200.0 / 3.0).abs() < 1e-9, "{densefusion}");
        assert_eq!(report.mean.lost, 1);
    }
}
