//! The dataset catalogue: every fact of the datasets the project reads, in one place below every
//! crate that uses them. [`Dataset`] names a family and answers for it: its name in
//! configurations, its level, its labels and their names, which are symmetric, its cameras and
//! the models its official preparation leaves out. The readers, the generator, the training
//! targets, the losses, the evaluators and the Python module all ask it; the tables it answers
//! from are the modules [`nocs`], [`ycb`] and [`linemod`].

use crate::camera::Intrinsics;

/// A dataset family. In configurations it is the `kind` of a `[[data.train]]`, `[data.val]` or
/// `[data.test]` section (`nocs`, `ycb`, `linemod`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Dataset {
    /// NOCS: CAMERA25, REAL275 and the generated NOCS-format data (category level).
    Nocs,
    /// YCB-Video (instance level).
    Ycb,
    /// LineMOD as DenseFusion preprocessed it (instance level).
    Linemod,
}

/// Whether a dataset's labels are categories (a pose for any instance of a class) or objects
/// (a pose for one known object).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Level {
    /// Category level (NOCS).
    Category,
    /// Instance level (YCB-Video, LineMOD).
    Instance,
}

/// A camera a dataset was recorded with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Its name in the dataset's documentation.
    pub name: &'static str,
    /// Its intrinsics.
    pub intrinsics: Intrinsics,
}

/// A model that a dataset's official preparation leaves out, with the part of the dataset it is
/// left out of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImproperModel {
    /// The part of the dataset (NOCS: `camera`, the CAMERA25 training models).
    pub part: &'static str,
    /// The model's name (NOCS: the ShapeNet model id of the meta file).
    pub model: &'static str,
}

impl Dataset {
    /// Every family, in the order the documentation lists them.
    pub const ALL: [Dataset; 3] = [Dataset::Nocs, Dataset::Ycb, Dataset::Linemod];

    /// Its name in configurations and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Nocs => "nocs",
            Self::Ycb => "ycb",
            Self::Linemod => "linemod",
        }
    }

    /// Its name in prose.
    pub const fn title(self) -> &'static str {
        match self {
            Self::Nocs => "NOCS",
            Self::Ycb => "YCB-Video",
            Self::Linemod => "LineMOD",
        }
    }

    /// Category or instance level.
    pub const fn level(self) -> Level {
        match self {
            Self::Nocs => Level::Category,
            Self::Ycb | Self::Linemod => Level::Instance,
        }
    }

    /// The labels a network is trained on, as `(label, name)` in label order: NOCS's six
    /// categories (class ids 1 to 6, the background left out), YCB-Video's 21 objects (label
    /// value = `classes.txt` index + 1) or LineMOD's 13 evaluated objects (object id, named
    /// `obj_01`, ... as its model files).
    pub fn labels(self) -> Vec<(u8, String)> {
        match self {
            Self::Nocs => (1u8..)
                .zip(&nocs::CLASS_NAMES[1..])
                .map(|(id, name)| (id, name.to_string()))
                .collect(),
            Self::Ycb => (1u8..)
                .zip(ycb::CLASSES)
                .map(|(id, name)| (id, name.to_string()))
                .collect(),
            Self::Linemod => linemod::OBJECTS
                .iter()
                .map(|&o| (o as u8, linemod::object_name(o)))
                .collect(),
        }
    }

    /// Whether the object or class of `label` (as [`Dataset::labels`] numbers them) is
    /// rotationally symmetric: NOCS's bottle, bowl and can (about their y axis); DenseFusion's
    /// five symmetric YCB-Video objects; LineMOD's eggbox and glue.
    pub fn is_symmetric(self, label: u32) -> bool {
        match self {
            Self::Nocs => nocs::SYMMETRIC_CLASSES
                .iter()
                .any(|&c| u32::from(c) == label),
            Self::Ycb => label > 0 && ycb::SYMMETRIC.contains(&((label - 1) as usize)),
            Self::Linemod => linemod::SYMMETRIC.contains(&label),
        }
    }

    /// The cameras the dataset was recorded with.
    pub const fn cameras(self) -> &'static [Camera] {
        match self {
            Self::Nocs => &nocs::CAMERAS,
            Self::Ycb => &ycb::CAMERAS,
            Self::Linemod => &linemod::CAMERAS,
        }
    }

    /// The models its official preparation leaves out.
    pub const fn improper_models(self) -> &'static [ImproperModel] {
        match self {
            Self::Nocs => &nocs::IMPROPER_MODELS,
            Self::Ycb | Self::Linemod => &[],
        }
    }

    /// Whether `model` of the dataset's `part` is one of [`Dataset::improper_models`].
    pub fn is_improper(self, part: &str, model: &str) -> bool {
        self.improper_models()
            .iter()
            .any(|m| m.part == part && m.model == model)
    }
}

impl std::fmt::Display for Dataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Dataset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|d| d.name() == s)
            .ok_or_else(|| format!("unknown dataset `{s}` (expected nocs, ycb or linemod)"))
    }
}

/// NOCS (CAMERA25, REAL275 and the generated NOCS-format data).
pub mod nocs {
    use super::{Camera, ImproperModel};
    use crate::camera::Intrinsics;

    /// Class names indexed by NOCS class id (0 is the background / distractor class).
    pub const CLASS_NAMES: [&str; 7] = ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"];
    /// Bottle, bowl and can: rotationally symmetric about their y axis (canonicalised in the
    /// training targets, maximised over in the evaluation).
    pub const SYMMETRIC_CLASSES: [u8; 3] = [1, 2, 4];
    /// ShapeNet synsets of the six classes, index = class id (0 is a distractor synset).
    pub const CLASS_SYNSETS: [&str; 7] = [
        "00000000", "02876657", "02880940", "02942699", "02946921", "03642806", "03797390",
    ];
    /// The class id of mugs (symmetric in the evaluation only when the handle is hidden).
    pub const MUG: u8 = 6;
    /// The CAMERA25 camera.
    pub const CAMERA: Intrinsics = Intrinsics {
        fx: 577.5,
        fy: 577.5,
        cx: 319.5,
        cy: 239.5,
    };
    /// The REAL275 camera.
    pub const REAL: Intrinsics = Intrinsics {
        fx: 591.0125,
        fy: 590.16775,
        cx: 322.525,
        cy: 244.11084,
    };
    /// Both cameras, named as the styles (`camera`, `real`).
    pub const CAMERAS: [Camera; 2] = [
        Camera {
            name: "camera",
            intrinsics: CAMERA,
        },
        Camera {
            name: "real",
            intrinsics: REAL,
        },
    ];
    /// The CAMERA25 training mug the official preparation skips.
    pub const IMPROPER_MODELS: [ImproperModel; 1] = [ImproperModel {
        part: "camera",
        model: "b9be7cfe653740eb7633a2dd89cec754",
    }];

    /// The name of class id `id`, or `None` outside 0..=6.
    pub fn class_name(id: i64) -> Option<&'static str> {
        usize::try_from(id)
            .ok()
            .and_then(|i| CLASS_NAMES.get(i).copied())
    }
}

/// YCB-Video.
pub mod ycb {
    use super::Camera;
    use crate::camera::Intrinsics;

    /// The 21 classes in `classes.txt` order (label value = index + 1).
    pub const CLASSES: [&str; 21] = [
        "002_master_chef_can",
        "003_cracker_box",
        "004_sugar_box",
        "005_tomato_soup_can",
        "006_mustard_bottle",
        "007_tuna_fish_can",
        "008_pudding_box",
        "009_gelatin_box",
        "010_potted_meat_can",
        "011_banana",
        "019_pitcher_base",
        "021_bleach_cleanser",
        "024_bowl",
        "025_mug",
        "035_power_drill",
        "036_wood_block",
        "037_scissors",
        "040_large_marker",
        "051_large_clamp",
        "052_extra_large_clamp",
        "061_foam_brick",
    ];
    /// DenseFusion's symmetric classes (0-based indices into `classes.txt`): bowl, wood block,
    /// large clamp, extra-large clamp, foam brick.
    pub const SYMMETRIC: [usize; 5] = [12, 15, 18, 19, 20];
    /// Camera 1 (videos below 60, and the synthetic frames).
    pub const CAMERA_1: Intrinsics = Intrinsics {
        fx: 1066.778,
        fy: 1067.487,
        cx: 312.9869,
        cy: 241.3109,
    };
    /// Camera 2 (videos 60 and above, training only).
    pub const CAMERA_2: Intrinsics = Intrinsics {
        fx: 1077.836,
        fy: 1078.189,
        cx: 323.7872,
        cy: 279.6921,
    };
    /// Both cameras.
    pub const CAMERAS: [Camera; 2] = [
        Camera {
            name: "camera 1",
            intrinsics: CAMERA_1,
        },
        Camera {
            name: "camera 2",
            intrinsics: CAMERA_2,
        },
    ];
    /// The first video recorded with camera 2.
    pub const FIRST_CAMERA_2_VIDEO: u32 = 60;

    /// The camera of a video id (`0048` → camera 1).
    pub fn camera_of_video(video: u32) -> Intrinsics {
        if video < FIRST_CAMERA_2_VIDEO {
            CAMERA_1
        } else {
            CAMERA_2
        }
    }
}

/// LineMOD (DenseFusion's preprocessing).
pub mod linemod {
    use super::Camera;
    use crate::camera::Intrinsics;

    /// The 13 evaluated objects.
    pub const OBJECTS: [u32; 13] = [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15];
    /// The evaluated objects' names, by object id.
    pub const NAMES: [(u32, &str); 13] = [
        (1, "ape"),
        (2, "benchvise"),
        (4, "cam"),
        (5, "can"),
        (6, "cat"),
        (8, "driller"),
        (9, "duck"),
        (10, "eggbox"),
        (11, "glue"),
        (12, "holepuncher"),
        (13, "iron"),
        (14, "lamp"),
        (15, "phone"),
    ];
    /// The symmetric ones (eggbox, glue): evaluated with ADD-S.
    pub const SYMMETRIC: [u32; 2] = [10, 11];
    /// The camera.
    pub const CAMERA: Intrinsics = Intrinsics {
        fx: 572.4114,
        fy: 573.57043,
        cx: 325.2611,
        cy: 242.04899,
    };
    /// The camera, as a list.
    pub const CAMERAS: [Camera; 1] = [Camera {
        name: "kinect",
        intrinsics: CAMERA,
    }];

    /// The name of evaluated object `id` (`ape`), or `None` for another id.
    pub fn object_title(id: u32) -> Option<&'static str> {
        NAMES.iter().find(|&&(o, _)| o == id).map(|&(_, name)| name)
    }

    /// The name of object `id`, as its model file (`obj_01`).
    pub fn object_name(id: u32) -> String {
        format!("obj_{id:02}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_symmetric_sets_name_the_right_objects() {
        let symmetric = |d: Dataset| -> Vec<String> {
            d.labels()
                .into_iter()
                .filter(|&(label, _)| d.is_symmetric(u32::from(label)))
                .map(|(_, name)| name)
                .collect()
        };
        assert_eq!(symmetric(Dataset::Nocs), ["bottle", "bowl", "can"]);
        assert_eq!(
            symmetric(Dataset::Ycb),
            [
                "024_bowl",
                "036_wood_block",
                "051_large_clamp",
                "052_extra_large_clamp",
                "061_foam_brick"
            ]
        );
        assert_eq!(symmetric(Dataset::Linemod), ["obj_10", "obj_11"]);
        assert!(!Dataset::Ycb.is_symmetric(0), "label 0 is the background");
        assert!(Dataset::Ycb.is_symmetric(13) && !Dataset::Ycb.is_symmetric(14));
    }

    #[test]
    fn names_parse_back_and_levels_split_the_families() {
        for d in Dataset::ALL {
            assert_eq!(d.name().parse::<Dataset>(), Ok(d));
            assert!(!d.cameras().is_empty());
        }
        let err = "nocs2".parse::<Dataset>().expect_err("unknown");
        assert!(err.contains("`nocs2`"), "{err}");
        assert_eq!(Dataset::Nocs.level(), Level::Category);
        assert_eq!(Dataset::Linemod.level(), Level::Instance);
        assert_eq!(Dataset::Ycb.labels().len(), 21);
        assert_eq!(Dataset::Linemod.labels()[0], (1, "obj_01".to_string()));
        assert!(Dataset::Nocs.is_improper("camera", "b9be7cfe653740eb7633a2dd89cec754"));
        assert!(!Dataset::Nocs.is_improper("real", "b9be7cfe653740eb7633a2dd89cec754"));
        assert_eq!(ycb::camera_of_video(59), ycb::CAMERA_1);
        assert_eq!(
            linemod::NAMES.map(|(id, _)| id),
            linemod::OBJECTS,
            "one name per evaluated object"
        );
        assert_eq!(linemod::object_title(10), Some("eggbox"));
        assert_eq!(ycb::camera_of_video(60), ycb::CAMERA_2);
    }
}
