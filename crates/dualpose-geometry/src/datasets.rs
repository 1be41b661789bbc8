//! The facts of the datasets, in one place below every crate that uses them: class names, the
//! symmetric classes and objects, and cameras. The readers, the training targets, the losses
//! and the evaluators all take them from here.

/// NOCS (CAMERA25, REAL275 and the generated NOCS-format data).
pub mod nocs {
    use crate::camera::Intrinsics;

    /// Class names indexed by NOCS class id (0 is the background / distractor class).
    pub const CLASS_NAMES: [&str; 7] = ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"];
    /// Bottle, bowl and can: rotationally symmetric about their y axis (canonicalised in the
    /// training targets, maximised over in the evaluation).
    pub const SYMMETRIC_CLASSES: [u8; 3] = [1, 2, 4];
    /// The class id of mugs (symmetric in the evaluation only when the handle is hidden).
    pub const MUG: u8 = 6;
    /// The CAMERA25 camera.
    pub const CAMERA: Intrinsics = Intrinsics::CAMERA;
    /// The REAL275 camera.
    pub const REAL: Intrinsics = Intrinsics::REAL;

    /// Whether class `id` is one of [`SYMMETRIC_CLASSES`].
    pub fn is_symmetric_class(id: i64) -> bool {
        SYMMETRIC_CLASSES.iter().any(|&c| i64::from(c) == id)
    }
}

/// YCB-Video.
pub mod ycb {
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

    /// Whether the object of label value `class_index` (1-based) is one of [`SYMMETRIC`].
    pub fn is_symmetric(class_index: u8) -> bool {
        class_index > 0 && SYMMETRIC.contains(&(usize::from(class_index) - 1))
    }
}

/// LineMOD (DenseFusion's preprocessing).
pub mod linemod {
    use crate::camera::Intrinsics;

    /// The 13 evaluated objects.
    pub const OBJECTS: [u32; 13] = [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15];
    /// The symmetric ones (eggbox, glue): evaluated with ADD-S.
    pub const SYMMETRIC: [u32; 2] = [10, 11];
    /// The camera.
    pub const CAMERA: Intrinsics = Intrinsics::LINEMOD;

    /// Whether object `obj_id` is one of [`SYMMETRIC`].
    pub fn is_symmetric(obj_id: u32) -> bool {
        SYMMETRIC.contains(&obj_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_symmetric_sets_name_the_right_objects() {
        let names: Vec<&str> = ycb::SYMMETRIC.iter().map(|&i| ycb::CLASSES[i]).collect();
        assert_eq!(
            names,
            [
                "024_bowl",
                "036_wood_block",
                "051_large_clamp",
                "052_extra_large_clamp",
                "061_foam_brick"
            ]
        );
        assert!(ycb::is_symmetric(13) && !ycb::is_symmetric(14) && !ycb::is_symmetric(0));
        assert!(
            linemod::is_symmetric(10) && linemod::is_symmetric(11) && !linemod::is_symmetric(9)
        );
        let symmetric: Vec<&str> = (0..7)
            .filter(|&c| nocs::is_symmetric_class(c))
            .map(|c| nocs::CLASS_NAMES[c as usize])
            .collect();
        assert_eq!(symmetric, ["bottle", "bowl", "can"]);
    }
}
