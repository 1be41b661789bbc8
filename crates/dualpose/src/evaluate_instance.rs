//! `dualpose eval` on the instance-level datasets: YCB-Video (ADD-S AUC, ADD(-S) AUC, < 2 cm)
//! and LineMOD (ADD, ADD-S for eggbox and glue, below 10 % of the diameter).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use dualpose_data::instance::masked_pixels;
use dualpose_data::nocs::{DepthMap, RgbImage, read_image_list};
use dualpose_eval::instance::{RigidPose, accuracy_below, add, add_s, adds_auc, linemod_passes};
use dualpose_geometry::camera::Intrinsics;
use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::similarity::Similarity;
use dualpose_model::DualPoseNet;
use dualpose_model::infer::{InferConfig, predict_instance, refine_prediction};
use dualpose_model::refine::RefineConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::TestSection;
use crate::progress::Progress;

/// What the instance-level evaluation needs from the command.
pub struct Setup<'a> {
    /// The inference network.
    pub model: &'a DualPoseNet,
    /// Its configuration.
    pub model_config: &'a dualpose_model::DualPoseNetConfig,
    /// The inference device.
    pub device: &'a burn::tensor::Device,
    /// The network on an autodiff device, for `--refine`.
    pub refine_model: Option<&'a (DualPoseNet, burn::tensor::Device)>,
    /// Inference settings.
    pub infer: InferConfig,
    /// Refinement settings.
    pub refine: RefineConfig,
    /// Evaluate only the first N frames.
    pub limit: Option<usize>,
    /// Output folder.
    pub out: &'a Path,
}

/// Model points and the box centre the network's translation refers to.
struct ObjectModel {
    points: Vec<Vector3<f64>>,
    centre: Vector3<f64>,
}

impl ObjectModel {
    fn new(points: Vec<Vector3<f64>>) -> Option<Self> {
        let first = *points.first()?;
        let (lo, hi) = points
            .iter()
            .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
        Some(Self {
            points,
            centre: (lo + hi) / 2.0,
        })
    }

    /// The rigid model-to-camera pose of a prediction (whose translation is the box centre).
    fn rigid(&self, pose: &Similarity) -> RigidPose {
        RigidPose {
            rotation: pose.rotation,
            translation: pose.translation - pose.rotation * self.centre,
        }
    }
}

/// Predicts one masked object; the explicit and (optionally) refined poses.
fn predict(
    setup: &Setup,
    color: &RgbImage,
    depth: &DepthMap,
    in_mask: impl Fn(usize) -> bool,
    intrinsics: &Intrinsics,
    rng: &mut ChaCha8Rng,
) -> Result<(Option<Similarity>, Option<Similarity>)> {
    let pixels = masked_pixels(color, depth, in_mask, None, intrinsics);
    let (flipped, colours) = pixels.network_points();
    let prediction = predict_instance(
        setup.model,
        setup.model_config,
        &flipped,
        &colours,
        &setup.infer,
        rng,
        setup.device,
    )?;
    if prediction.passes == 0 {
        return Ok((None, None));
    }
    let refined = match setup.refine_model {
        Some((model, ad)) => {
            let mut p = prediction.clone();
            refine_prediction(model, &mut p, &setup.refine, ad)?;
            Some(p.pose)
        }
        None => None,
    };
    Ok((Some(prediction.pose), refined))
}

#[derive(Debug, Default, Serialize)]
struct ClassResult {
    instances: usize,
    failed: usize,
    adds_auc: f64,
    add_auc: f64,
    below_2cm: f64,
    accuracy: Option<f64>,
}

/// Distances of one variant per class: (ADD-S, ADD or ADD(-S), passed).
type Distances = BTreeMap<String, Vec<(f64, f64, bool)>>;

fn summarise(distances: &Distances, linemod: bool) -> BTreeMap<String, ClassResult> {
    let mut out = BTreeMap::new();
    let mut all = Vec::new();
    for (name, d) in distances {
        let adds: Vec<f64> = d.iter().map(|x| x.0).collect();
        let addx: Vec<f64> = d.iter().map(|x| x.1).collect();
        let failed = d.iter().filter(|x| !x.0.is_finite()).count();
        out.insert(
            name.clone(),
            ClassResult {
                instances: d.len(),
                failed,
                adds_auc: 100.0 * adds_auc(&adds, 0.1),
                add_auc: 100.0 * adds_auc(&addx, 0.1),
                below_2cm: 100.0 * accuracy_below(&adds, 0.02),
                accuracy: linemod.then(|| {
                    100.0 * d.iter().filter(|x| x.2).count() as f64 / d.len().max(1) as f64
                }),
            },
        );
        all.extend(d.iter().copied());
    }
    let mean = |f: &dyn Fn(&ClassResult) -> f64| {
        out.values().map(f).sum::<f64>() / out.len().max(1) as f64
    };
    let summary = ClassResult {
        instances: all.len(),
        failed: all.iter().filter(|x| !x.0.is_finite()).count(),
        adds_auc: mean(&|c| c.adds_auc),
        add_auc: mean(&|c| c.add_auc),
        below_2cm: mean(&|c| c.below_2cm),
        accuracy: linemod.then(|| mean(&|c| c.accuracy.unwrap_or(0.0))),
    };
    out.insert("mean".into(), summary);
    out
}

fn write_report(
    out: &Path,
    variant: &str,
    results: &BTreeMap<String, ClassResult>,
    linemod: bool,
) -> Result<String> {
    let dir = out.join(variant);
    std::fs::create_dir_all(&dir)?;
    let mut table = if linemod {
        String::from(
            "| object | instances | ADD(-S) < 0.1 d (%) | ADD-S AUC | ADD AUC |\n|---|---|---|---|---|\n",
        )
    } else {
        String::from(
            "| class | instances | ADD-S AUC | ADD(-S) AUC | ADD-S < 2 cm (%) |\n|---|---|---|---|---|\n",
        )
    };
    for (name, r) in results {
        if linemod {
            table.push_str(&format!(
                "| {name} | {} | {:.1} | {:.1} | {:.1} |\n",
                r.instances,
                r.accuracy.unwrap_or(0.0),
                r.adds_auc,
                r.add_auc
            ));
        } else {
            table.push_str(&format!(
                "| {name} | {} | {:.1} | {:.1} | {:.1} |\n",
                r.instances, r.adds_auc, r.add_auc, r.below_2cm
            ));
        }
    }
    dualpose_data::write_atomically(
        &dir.join("report.json"),
        serde_json::to_string_pretty(results)?.as_bytes(),
    )?;
    dualpose_data::write_atomically(
        &dir.join("report.md"),
        format!("# {variant}\n\n{table}").as_bytes(),
    )?;
    Ok(table)
}

fn find_prefix(root: &Path, entry: &str) -> Option<PathBuf> {
    [root.join(entry), root.join("data").join(entry)]
        .into_iter()
        .find(|p| dualpose_data::ycb::frame_paths(p)[0].is_file())
}

/// Evaluates a YCB-Video or LineMOD test split.
pub fn run(test: &TestSection, setup: &Setup) -> Result<()> {
    let linemod = test.kind == "linemod";
    let mut explicit: Distances = BTreeMap::new();
    let mut refined: Distances = BTreeMap::new();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let record = |d: &mut Distances,
                  name: &str,
                  model: &ObjectModel,
                  gt: &RigidPose,
                  est: Option<Similarity>,
                  symmetric: bool,
                  diameter: Option<f64>| {
        let (s, x, passed) = match est {
            Some(pose) => {
                let e = model.rigid(&pose);
                let s = add_s(&model.points, gt, &e);
                let x = if symmetric {
                    s
                } else {
                    add(&model.points, gt, &e)
                };
                (s, x, diameter.is_some_and(|d| linemod_passes(x, d)))
            }
            None => (f64::INFINITY, f64::INFINITY, false),
        };
        d.entry(name.to_string()).or_default().push((s, x, passed));
    };
    if linemod {
        let objects = if test.objects.is_empty() {
            dualpose_data::linemod::OBJECTS.to_vec()
        } else {
            test.objects.clone()
        };
        let info =
            dualpose_data::linemod::read_models_info(&test.root.join("models/models_info.yml"))?;
        let mut frames = Vec::new();
        for &obj in &objects {
            let list = dualpose_data::linemod::object_dir(&test.root, obj)
                .join(format!("{}.txt", test.list));
            for f in dualpose_data::linemod::read_frame_list(&list)
                .with_context(|| format!("reading {}", list.display()))?
            {
                frames.push((obj, f));
            }
        }
        if let Some(n) = setup.limit {
            frames.truncate(n);
        }
        let progress = Progress::new("eval", "frames");
        let mut models: BTreeMap<u32, ObjectModel> = BTreeMap::new();
        let mut gts: BTreeMap<u32, BTreeMap<u32, Vec<dualpose_data::linemod::LinemodPose>>> =
            BTreeMap::new();
        for (k, &(obj, frame_id)) in frames.iter().enumerate() {
            if let std::collections::btree_map::Entry::Vacant(slot) = models.entry(obj) {
                let ply = test.root.join("models").join(format!("obj_{obj:02}.ply"));
                let points = dualpose_data::ply::read_ply_vertices(&ply)?
                    .into_iter()
                    .map(|p| p / 1000.0)
                    .collect();
                slot.insert(
                    ObjectModel::new(points)
                        .with_context(|| format!("{}: no vertices", ply.display()))?,
                );
                let gt = dualpose_data::linemod::object_dir(&test.root, obj).join("gt.yml");
                gts.insert(obj, dualpose_data::linemod::read_gt(&gt)?);
            }
            let pose = gts[&obj]
                .get(&frame_id)
                .and_then(|p| p.iter().find(|a| a.obj_id == obj))
                .with_context(|| {
                    format!("object {obj} frame {frame_id}: no annotation in gt.yml")
                })?;
            let gt = RigidPose {
                rotation: pose.rotation,
                translation: pose.translation_mm / 1000.0,
            };
            let frame = dualpose_data::linemod::read_frame(&test.root, obj, frame_id, test.segnet)?;
            let (e, r) = predict(
                setup,
                &frame.color,
                &frame.depth,
                |i| frame.mask[i],
                &dualpose_data::linemod::INTRINSICS,
                &mut rng,
            )?;
            let diameter = info.get(&obj).map_or(f64::NAN, |m| m.diameter / 1000.0);
            let name = format!("{obj:02}");
            let model = &models[&obj];
            let symmetric = dualpose_data::linemod::SYMMETRIC.contains(&obj);
            let limit = Some(diameter);
            record(&mut explicit, &name, model, &gt, e, symmetric, limit);
            if setup.refine_model.is_some() {
                record(&mut refined, &name, model, &gt, r, symmetric, limit);
            }
            progress.update(k + 1, frames.len(), "");
        }
    } else {
        let list = test.root.join(&test.list);
        let mut frames =
            read_image_list(&list).with_context(|| format!("reading {}", list.display()))?;
        if let Some(n) = setup.limit {
            frames.truncate(n);
        }
        let classes = dualpose_data::ycb::read_classes(&test.root.join(&test.classes))?;
        let mut models: BTreeMap<usize, ObjectModel> = BTreeMap::new();
        let progress = Progress::new("eval", "frames");
        for (k, entry) in frames.iter().enumerate() {
            let prefix = find_prefix(&test.root, entry).with_context(|| {
                format!("frame `{entry}` not found under {}", test.root.display())
            })?;
            let frame = dualpose_data::ycb::read_frame(&prefix)?;
            // PoseCNN's segmentation of keyframe k is `NNNNNN.mat` by position in the list.
            let segmentation = if test.posecnn.as_os_str().is_empty() {
                None
            } else {
                let path = test.root.join(&test.posecnn).join(format!("{k:06}.mat"));
                let (w, h) = (frame.color.width as usize, frame.color.height as usize);
                Some(dualpose_data::ycb::read_posecnn(&path, w, h)?)
            };
            let video = entry
                .trim_start_matches("data/")
                .split('/')
                .next()
                .and_then(|v| v.parse::<u32>().ok())
                .unwrap_or(0);
            let intrinsics = frame
                .meta
                .intrinsics
                .unwrap_or_else(|| dualpose_data::ycb::camera_of_video(video));
            for object in &frame.meta.objects {
                let c = object.class_index as usize;
                let Some(name) = classes.get(c - 1) else {
                    bail!("{}: class index {c} beyond classes.txt", prefix.display());
                };
                if let std::collections::btree_map::Entry::Vacant(slot) = models.entry(c) {
                    let path = test.root.join(&test.models).join(name).join("points.xyz");
                    let points = dualpose_data::ycb::read_points_xyz(&path)?;
                    slot.insert(
                        ObjectModel::new(points)
                            .with_context(|| format!("{}: no points", path.display()))?,
                    );
                }
                let gt = RigidPose {
                    rotation: object.rotation,
                    translation: object.translation,
                };
                let label = c as u8;
                // The mask from PoseCNN's label image when given, else the ground truth's; a
                // class PoseCNN did not detect is a miss.
                let labels = segmentation.as_ref().map_or(&frame.label, |seg| &seg.label);
                let detected = segmentation
                    .as_ref()
                    .is_none_or(|seg| seg.classes.contains(&object.class_index));
                let (e, r) = if detected {
                    predict(
                        setup,
                        &frame.color,
                        &frame.depth,
                        |i| labels[i] == label,
                        &intrinsics,
                        &mut rng,
                    )?
                } else {
                    (None, None)
                };
                let symmetric = dualpose_data::ycb::SYMMETRIC.contains(&(c - 1));
                record(&mut explicit, name, &models[&c], &gt, e, symmetric, None);
                if setup.refine_model.is_some() {
                    record(&mut refined, name, &models[&c], &gt, r, symmetric, None);
                }
            }
            progress.update(k + 1, frames.len(), "");
        }
    }
    let mut variants = vec![("explicit", explicit)];
    if setup.refine_model.is_some() {
        variants.push(("refined", refined));
    }
    for (name, distances) in &variants {
        let table = write_report(setup.out, name, &summarise(distances, linemod), linemod)?;
        println!("\n== {name} ==\n{table}");
    }
    println!("reports in {}", setup.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualpose_data::png_io::{write_png_u8, write_png_u16};

    fn fixtures(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures")
            .join(name)
    }

    /// The explicit variant's `report.json` under an output folder.
    fn read_report(out: &Path) -> serde_json::Value {
        let text = std::fs::read_to_string(out.join("explicit/report.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    #[test]
    fn ycb_and_linemod_splits_give_reports() {
        let dir = std::env::temp_dir().join(format!("dualpose-eval-il-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let device = crate::backend::device_for("flex").unwrap();
        let config = dualpose_model::DualPoseNetConfig::small();
        device.seed(0);
        let model = config.init(&device).unwrap();
        let inside = |i: usize| (8..40).contains(&(i / 48)) && (8..40).contains(&(i % 48));
        // YCB: one 48 x 48 frame with object 1 visible; the fixture meta and a point model.
        let ycb = dir.join("ycb");
        let prefix = ycb.join("data/0048/000001");
        std::fs::create_dir_all(prefix.parent().unwrap()).unwrap();
        let [c, d, l, m] = dualpose_data::ycb::frame_paths(&prefix);
        write_png_u8(&c, 48, 48, 3, &[90; 48 * 48 * 3]).unwrap();
        write_png_u16(
            &d,
            48,
            48,
            &(0..48 * 48)
                .map(|i| if inside(i) { 8000 + (i % 7) as u16 } else { 0 })
                .collect::<Vec<_>>(),
        )
        .unwrap();
        write_png_u8(
            &l,
            48,
            48,
            1,
            &(0..48 * 48)
                .map(|i| u8::from(inside(i)))
                .collect::<Vec<_>>(),
        )
        .unwrap();
        std::fs::copy(fixtures("ycb").join("meta_compressed.mat"), &m).unwrap();
        std::fs::write(ycb.join("classes.txt"), "can\nb\nc\nd\ne\n").unwrap();
        std::fs::write(ycb.join("keyframes.txt"), "0048/000001\n").unwrap();
        for name in ["can", "e"] {
            let folder = ycb.join("models").join(name);
            std::fs::create_dir_all(&folder).unwrap();
            std::fs::write(
                folder.join("points.xyz"),
                "0 0 0\n0.05 0.02 0.01\n-0.03 0.04 0.02\n",
            )
            .unwrap();
        }
        let test: TestSection = toml::from_str(&format!(
            "kind = \"ycb\"\nroot = \"{}\"\nlist = \"keyframes.txt\"\nclasses = \"classes.txt\"",
            ycb.display()
        ))
        .unwrap();
        let setup = Setup {
            model: &model,
            model_config: &config,
            device: &device,
            refine_model: None,
            infer: InferConfig::default(),
            refine: RefineConfig::default(),
            limit: None,
            out: &dir.join("ycb-out"),
        };
        run(&test, &setup).unwrap();
        let report = read_report(&dir.join("ycb-out"));
        assert_eq!(report["can"]["instances"], 1);
        // Object 5 is listed but not visible: a failure, not a skip.
        assert_eq!(report["e"]["failed"], 1);
        assert!(report["mean"]["adds_auc"].as_f64().unwrap() >= 0.0);

        // The same keyframe with PoseCNN's segmentation: class 1 is segmented as in the labels
        // (the same prediction), class 5 is not detected (a miss), class 3 is not in the frame.
        let posecnn = ycb.join("results_PoseCNN_RSS2018");
        std::fs::create_dir_all(&posecnn).unwrap();
        std::fs::copy(
            fixtures("ycb").join("posecnn_000000.mat"),
            posecnn.join("000000.mat"),
        )
        .unwrap();
        let with_posecnn = TestSection {
            posecnn: "results_PoseCNN_RSS2018".into(),
            ..test.clone()
        };
        let posecnn_setup = Setup {
            out: &dir.join("ycb-posecnn"),
            ..setup
        };
        run(&with_posecnn, &posecnn_setup).unwrap();
        let again = read_report(&dir.join("ycb-posecnn"));
        assert_eq!(again["can"]["instances"], report["can"]["instances"]);
        assert_eq!(again["can"]["failed"], report["can"]["failed"]);
        let auc = |r: &serde_json::Value| r["can"]["adds_auc"].as_f64().unwrap();
        assert!((auc(&again) - auc(&report)).abs() < 1e-6);
        assert_eq!(again["e"]["failed"], 1);
        // A keyframe without its results file is an error naming the file.
        std::fs::remove_file(posecnn.join("000000.mat")).unwrap();
        let err = format!("{:#}", run(&with_posecnn, &posecnn_setup).unwrap_err());
        assert!(err.contains("000000.mat"), "{err}");

        // LineMOD: object 1, frame 0.
        let lm = dir.join("linemod");
        let obj = dualpose_data::linemod::object_dir(&lm, 1);
        for sub in ["rgb", "depth", "mask"] {
            std::fs::create_dir_all(obj.join(sub)).unwrap();
        }
        std::fs::copy(fixtures("linemod").join("gt.yml"), obj.join("gt.yml")).unwrap();
        std::fs::write(obj.join("test.txt"), "0000\n").unwrap();
        std::fs::create_dir_all(lm.join("models")).unwrap();
        std::fs::copy(
            fixtures("linemod").join("obj_01.ply"),
            lm.join("models/obj_01.ply"),
        )
        .unwrap();
        std::fs::copy(
            fixtures("linemod").join("models_info.yml"),
            lm.join("models/models_info.yml"),
        )
        .unwrap();
        write_png_u8(&obj.join("rgb/0000.png"), 48, 48, 3, &[60; 48 * 48 * 3]).unwrap();
        write_png_u16(&obj.join("depth/0000.png"), 48, 48, &[1000; 48 * 48]).unwrap();
        let mask: Vec<u8> = (0..48 * 48)
            .flat_map(|i| if inside(i) { [255; 3] } else { [0; 3] })
            .collect();
        write_png_u8(&obj.join("mask/0000.png"), 48, 48, 3, &mask).unwrap();
        let test: TestSection = toml::from_str(&format!(
            "kind = \"linemod\"\nroot = \"{}\"\nlist = \"test\"\nobjects = [1]",
            lm.display()
        ))
        .unwrap();
        let setup = Setup {
            out: &dir.join("lm-out"),
            ..setup
        };
        run(&test, &setup).unwrap();
        let report = read_report(&dir.join("lm-out"));
        assert_eq!(report["01"]["instances"], 1);
        // An untrained network does not pass the 10 % rule.
        assert_eq!(report["01"]["accuracy"], 0.0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
