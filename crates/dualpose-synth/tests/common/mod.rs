//! Helpers shared by the preparation tests: a temporary folder and the job over a generated
//! CAMERA-style training list.

use std::path::{Path, PathBuf};

use dualpose_data::nocs::{Style, read_image_list};
use dualpose_data::prepare::{DatasetKind, PipelineSettings, PoseSource, PrepareJob};
use dualpose_synth::{SynthConfig, generate};

/// A folder under the system's temporary folder, removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// `dualpose-prepare-<name>-<pid>`, emptied first.
    pub fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("dualpose-prepare-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A generated CAMERA-style set of `images` images (`views` per scene, 2 training and 1 test
/// shapes per class) in `<dir>/data`; its root.
pub fn dataset(dir: &TempDir, images: usize, seed: u64, views: usize) -> PathBuf {
    let root = dir.0.join("data");
    let mut config = SynthConfig::new(Style::Camera, images, seed);
    config.views_per_scene = views;
    config.train_models = 2;
    config.test_models = 1;
    config.threads = 2;
    generate(&config, &root, &|_, _| {}).unwrap();
    root
}

/// The job of the generated CAMERA training list under `root` (16 x 16 maps, 128 points, the
/// exact form, stopping at the first unreadable frame).
pub fn job(root: &Path, source: PoseSource, threads: usize) -> PrepareJob {
    PrepareJob {
        root: root.to_path_buf(),
        images: read_image_list(&root.join("CAMERA/train_list.txt")).unwrap(),
        dataset: DatasetKind::Nocs,
        style: Style::Camera,
        pose_source: source,
        composed_depth: false,
        pipeline: PipelineSettings {
            grid: 16,
            n_points: 128,
            min_points: 64,
        },
        seed: 5,
        shard_records: 4,
        threads,
        policy: Default::default(),
        form: Default::default(),
    }
}
