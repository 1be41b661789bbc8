//! Instance-level scoring in the shape of the NOCS evaluator: an [`InstanceEvaluator`]
//! accumulates each object's ADD-S and ADD (ADD-S for symmetric objects) frame by frame, and
//! [`InstanceEvaluator::finish`] gives the [`InstanceReport`] per object and its mean, written as
//! `report.json` and `report.md`. [`write_summary`] puts several variants side by side
//! (`summary.md`, `summary.json`).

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
                }
            }
            None => Distance {
                adds: f64::INFINITY,
                add: f64::INFINITY,
                passed: false,
            },
        };
        self.distances
            .entry(truth.name.to_string())
            .or_default()
            .push(distance);
    }

    /// The figures per object and their mean over objects (`mean`).
    pub fn finish(&self) -> InstanceReport {
        let mut classes = BTreeMap::new();
        let mut all = Vec::new();
        for (name, d) in &self.distances {
            classes.insert(name.clone(), self.figures(d));
            all.extend(d.iter().copied());
        }
        let mean = |f: &dyn Fn(&ClassResult) -> f64| {
            classes.values().map(f).sum::<f64>() / classes.len().max(1) as f64
        };
        let linemod = self.protocol == Protocol::Linemod;
        let summary = ClassResult {
            instances: all.len(),
            failed: all.iter().filter(|x| !x.adds.is_finite()).count(),
            adds_auc: mean(&|c| c.adds_auc),
            add_auc: mean(&|c| c.add_auc),
            below_2cm: mean(&|c| c.below_2cm),
            accuracy: linemod.then(|| mean(&|c| c.accuracy.unwrap_or(0.0))),
        };
        classes.insert("mean".into(), summary);
        InstanceReport {
            protocol: self.protocol,
            classes,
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
}

/// The report of one variant: per object and `mean`.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceReport {
    /// Which figures it shows.
    pub protocol: Protocol,
    /// Per object (by name) and `mean`.
    pub classes: BTreeMap<String, ClassResult>,
}

impl InstanceReport {
    /// The mean over objects.
    pub fn mean(&self) -> Option<&ClassResult> {
        self.classes.get("mean")
    }

    /// The Markdown table.
    pub fn table(&self) -> String {
        let mut table = match self.protocol {
            Protocol::Linemod => String::from(
                "| object | instances | ADD(-S) < 0.1 d (%) | ADD-S AUC | ADD AUC |\n|---|---|---|---|---|\n",
            ),
            Protocol::Ycb => String::from(
                "| class | instances | ADD-S AUC | ADD(-S) AUC | ADD-S < 2 cm (%) |\n|---|---|---|---|---|\n",
            ),
        };
        for (name, r) in &self.classes {
            let [a, b, c] = self.headline(r);
            table.push_str(&format!(
                "| {name} | {} | {a:.1} | {b:.1} | {c:.1} |\n",
                r.instances
            ));
        }
        table
    }

    /// The three figures of a row, in the table's order.
    fn headline(&self, r: &ClassResult) -> [f64; 3] {
        match self.protocol {
            Protocol::Linemod => [r.accuracy.unwrap_or(0.0), r.adds_auc, r.add_auc],
            Protocol::Ycb => [r.adds_auc, r.add_auc, r.below_2cm],
        }
    }

    /// `report.json` (per object and `mean`) and `report.md` (the table under `title`) in `dir`.
    pub fn write(&self, dir: &Path, title: &str) -> Result<(), EvalError> {
        let json = serde_json::to_string_pretty(&self.classes).map_err(|e| EvalError::Content {
            path: dir.display().to_string(),
            message: e.to_string(),
        })?;
        write_file(&dir.join("report.json"), json.as_bytes())?;
        let md = format!("# {title}\n\n{}", self.table());
        write_file(&dir.join("report.md"), md.as_bytes())
    }
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    dualpose_io::write_atomically(path, bytes).map_err(|source| EvalError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// One variant's mean figures, a row of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VariantRow {
    /// The variant's name.
    pub variant: String,
    /// Its mean over objects.
    #[serde(flatten)]
    pub mean: ClassResult,
}

/// `summary.md` (the variants' mean figures side by side) and `summary.json` in `out`; returns
/// the Markdown.
pub fn write_summary(out: &Path, reports: &[(&str, &InstanceReport)]) -> Result<String, EvalError> {
    let linemod = reports
        .first()
        .is_some_and(|(_, r)| r.protocol == Protocol::Linemod);
    let mut table = if linemod {
        String::from(
            "| variant | objects | ADD(-S) < 0.1 d (%) | ADD-S AUC | ADD AUC |\n|---|---|---|---|---|\n",
        )
    } else {
        String::from(
            "| variant | objects | ADD-S AUC | ADD(-S) AUC | ADD-S < 2 cm (%) |\n|---|---|---|---|---|\n",
        )
    };
    let mut rows = Vec::new();
    for (name, report) in reports {
        let mean = report.mean().cloned().unwrap_or_default();
        let [a, b, c] = report.headline(&mean);
        table.push_str(&format!(
            "| {name} | {} | {a:.1} | {b:.1} | {c:.1} |\n",
            mean.instances
        ));
        rows.push(VariantRow {
            variant: name.to_string(),
            mean,
        });
    }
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

    #[test]
    fn distances_accumulate_per_object_into_figures_and_a_mean() {
        let model = cube();
        assert_eq!(model.centre, Vector3::new(0.05, 0.05, 0.1));
        let truth = Truth {
            name: "cube",
            model: &model,
            gt: model.rigid(&at(Vector3::new(0.0, 0.0, 1.0))),
            symmetric: false,
            diameter: Some(0.1),
        };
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
        let cube = &report.classes["cube"];
        assert_eq!((cube.instances, cube.failed), (4, 1));
        // 0 and 5 mm pass the 10 mm rule; 5 cm and the miss do not.
        assert_eq!(cube.accuracy, Some(50.0));
        assert_eq!(report.classes["other"].accuracy, Some(100.0));
        let mean = report.mean().expect("mean");
        assert_eq!((mean.instances, mean.failed), (5, 1));
        assert_eq!(
            mean.accuracy,
            Some(75.0),
            "the mean over objects, not instances"
        );
        assert!(report.table().contains("| cube | 4 | 50.0 |"));
        let dir =
            std::env::temp_dir().join(format!("dualpose-instance-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("folder");
        report.write(&dir, "explicit").expect("report");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("json"))
                .expect("parse");
        assert_eq!(json["mean"]["accuracy"], 75.0);
        let summary =
            write_summary(&dir, &[("explicit", &report), ("iterative", &report)]).expect("summary");
        assert!(summary.contains("| iterative | 5 | 75.0 |"), "{summary}");
        let rows: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("json"))
                .expect("parse");
        assert_eq!(rows[1]["variant"], "iterative");
        assert_eq!(rows[1]["accuracy"], 75.0);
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
        assert!(s.classes["box"].add_auc > 99.0, "{:?}", s.classes["box"]);
        assert!(p.classes["box"].add_auc < s.classes["box"].add_auc);
        assert_eq!(p.classes["box"].accuracy, None);
    }
}
