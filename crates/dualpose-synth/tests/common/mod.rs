//! Helpers shared by the preparation tests: a temporary folder and the job over a generated
//! CAMERA-style training list.

use std::path::{Path, PathBuf};

use dualpose_data::nocs::{Style, read_image_list};
use dualpose_data::prepare::{DatasetKind, PipelineSettings, PoseSource, PrepareJob};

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
