//! The lines `dualpose synth` prints about what a generation wrote.

use std::path::Path;

use dualpose_geometry::datasets::nocs::CLASS_NAMES;

use crate::{Generated, InstanceSummary, SynthSummary, instance_level};

impl Generated {
    /// What was written to `root` on `threads` threads ([`SynthSummary::describe`],
    /// [`InstanceSummary::describe`]).
    pub fn describe(&self, root: &Path, threads: usize) -> String {
        match self {
            Generated::Nocs(s) => s.describe(root, threads),
            Generated::Instance(s) => s.describe(root, threads),
        }
    }
}

impl SynthSummary {
    /// Images per split, the rate, and the visible instances per class.
    pub fn describe(&self, root: &Path, threads: usize) -> String {
        let images: usize = self.images.iter().sum();
        let counts: Vec<String> = (0..CLASS_NAMES.len())
            .map(|c| {
                let name = if c == 0 { "distractor" } else { CLASS_NAMES[c] };
                format!("{name} {}", self.instances[c])
            })
            .collect();
        format!(
            "wrote {images} images to {} (train {}, holdout {}, test {}) in {:.1} s: {:.2} images/s on {threads} threads\nvisible instances: {}",
            root.display(),
            self.images[0],
            self.images[1],
            self.images[2],
            self.seconds,
            images as f64 / self.seconds.max(1e-9),
            counts.join(", ")
        )
    }
}

impl InstanceSummary {
    /// Frames per split with their lists, the rate, and the annotated objects.
    pub fn describe(&self, root: &Path, threads: usize) -> String {
        let frames: usize = self.frames.iter().sum();
        let [train, val, test] = instance_level::split_lists(self.style);
        let objects: Vec<String> = self
            .objects
            .iter()
            .map(|o| {
                let symmetric = if o.symmetric { " (symmetric)" } else { "" };
                format!("{} {}{symmetric}", o.label, o.name)
            })
            .collect();
        format!(
            "wrote {frames} frames to {} (train {} in {train}, validation {} in {val}, test {} in {test}) in {:.1} s: {:.2} frames/s on {threads} threads\n{} annotated objects; instances: {}",
            root.display(),
            self.frames[0],
            self.frames[1],
            self.frames[2],
            self.seconds,
            frames as f64 / self.seconds.max(1e-9),
            self.annotations,
            objects.join(", ")
        )
    }
}
