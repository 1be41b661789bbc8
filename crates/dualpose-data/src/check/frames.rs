//! The checks of one frame, per layout.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use super::{Layout, Problem, ProblemKind, SplitCheck};
use crate::DataError;
use crate::linemod::LinemodPose;
use crate::nocs::{FramePaths, ModelRef, Style};
use crate::png_io::{PngDefect, PngHeader, inspect_png};

/// What checking one frame found.
#[derive(Debug, Default)]
pub(super) struct FrameCheck {
    /// Files opened.
    pub files: usize,
    /// Problems, in the order found.
    pub problems: Vec<Problem>,
}

/// A LineMOD object's `gt.yml`, or why it could not be read.
type GroundTruth = Result<Arc<BTreeMap<u32, Vec<LinemodPose>>>, (ProblemKind, PathBuf, String)>;

/// Checks the frames of one split; models and per-object annotations are read once and shared
/// by the threads.
pub struct FrameChecker<'a> {
    split: &'a SplitCheck,
    /// YCB's class names (empty elsewhere, or when `classes.txt` is unreadable).
    classes: Vec<String>,
    /// Problems of the split itself.
    setup: Vec<Problem>,
    /// A model file (its first candidate) to what is wrong with it, `None` when it reads.
    models: Mutex<HashMap<PathBuf, Option<String>>>,
    /// LineMOD object id to its annotations.
    ground_truth: Mutex<HashMap<u32, GroundTruth>>,
}

impl<'a> FrameChecker<'a> {
    /// A checker of `split`'s frames (reading YCB's `classes.txt` once).
    pub fn new(split: &'a SplitCheck) -> Self {
        let mut setup = Vec::new();
        let classes = match &split.layout {
            Layout::Ycb { classes, .. } => {
                let path = split.root.join(classes);
                crate::ycb::read_classes(&path).unwrap_or_else(|e| {
                    setup.push(Problem {
                        kind: kind_of_read(&e, ProblemKind::MalformedMeta),
                        frame: String::new(),
                        path,
                        message: e.message(),
                    });
                    Vec::new()
                })
            }
            _ => Vec::new(),
        };
        Self {
            split,
            classes,
            setup,
            models: Mutex::new(HashMap::new()),
            ground_truth: Mutex::new(HashMap::new()),
        }
    }

    /// The problems of the split itself.
    pub(super) fn setup_problems(&self) -> Vec<Problem> {
        self.setup.clone()
    }

    /// Files the split's setup read.
    pub(super) fn setup_files(&self) -> usize {
        usize::from(matches!(self.split.layout, Layout::Ycb { .. }))
    }

    /// The problems of frame `index` of the split, in the order found.
    pub fn problems(&self, index: usize) -> Vec<Problem> {
        self.check(index).problems
    }

    pub(super) fn check(&self, index: usize) -> FrameCheck {
        let Some(entry) = self.split.frames.get(index) else {
            return FrameCheck::default();
        };
        let mut frame = Frame {
            entry,
            check: FrameCheck::default(),
        };
        match &self.split.layout {
            Layout::Nocs {
                style,
                composed_depth,
                labels,
            } => self.nocs(&mut frame, *style, *composed_depth, *labels),
            Layout::NocsDetections => self.nocs_detections(&mut frame),
            Layout::Ycb {
                models, posecnn, ..
            } => self.ycb(&mut frame, index, models, posecnn.as_deref()),
            Layout::Linemod { segnet } => self.linemod(&mut frame, *segnet),
        }
        frame.check
    }

    fn nocs(&self, frame: &mut Frame, style: Style, composed_depth: bool, labels: bool) {
        let style_dir = self.split.root.join(match style {
            Style::Camera => "CAMERA",
            Style::Real => "Real",
        });
        let prefix = style_dir.join(frame.entry);
        let mut paths = FramePaths::new(&prefix);
        if composed_depth {
            paths = paths.with_composed_depth(&self.split.root, frame.entry);
        }
        let mut required = vec![&paths.color, &paths.depth, &paths.mask, &paths.coord];
        required.push(&paths.meta);
        if labels {
            required.push(&paths.label);
        }
        if !frame.present(&prefix, &required) {
            return;
        }
        let color = frame.png(&paths.color, Expect::Color);
        let depth = frame.png(&paths.depth, Expect::Depth { sixteen_bit: false });
        let coord = frame.png(&paths.coord, Expect::Color);
        let mask = frame.decoded(&paths.mask, crate::nocs::read_mask);
        frame.same_size(
            &paths.color,
            color,
            &[
                (&paths.depth, dims(depth)),
                (&paths.coord, dims(coord)),
                (&paths.mask, mask.map(|m| (m.width, m.height))),
            ],
        );
        if paths.meta.is_file() {
            frame.check.files += 1;
            match crate::nocs::read_meta(&paths.meta) {
                Ok(meta) => {
                    for entry in meta.iter().filter(|e| e.is_trained_on(style)) {
                        self.nocs_model(frame, &entry.model);
                    }
                }
                Err(e) => frame.read_error(&e, ProblemKind::MalformedMeta),
            }
        }
        if labels && paths.label.is_file() {
            frame.check.files += 1;
            if let Err(e) = crate::nocs::read_label(&paths.label) {
                frame.read_error(&e, ProblemKind::MalformedMeta);
            }
        }
    }

    fn nocs_model(&self, frame: &mut Frame, model: &ModelRef) {
        let models = self.split.root.join("obj_models");
        let key = crate::nocs::model_extents_files(&models, model)[0].clone();
        let problem = self.model(&key, || {
            crate::nocs::read_model_extents(&models, model).map(|_| ())
        });
        if let Some(message) = problem {
            frame.problem(ProblemKind::MissingModel, &key, message);
        }
    }

    /// What is wrong with the model file `key`, read once by `read`.
    fn model(&self, key: &Path, read: impl FnOnce() -> Result<(), DataError>) -> Option<String> {
        if let Ok(known) = self.models.lock()
            && let Some(found) = known.get(key)
        {
            return found.clone();
        }
        let found = read().err().map(|e| match e {
            DataError::Missing { .. } => "the model file is missing".to_string(),
            other => format!("the model file does not read: {}", other.message()),
        });
        if let Ok(mut known) = self.models.lock() {
            known.insert(key.to_path_buf(), found.clone());
        }
        found
    }

    fn nocs_detections(&self, frame: &mut Frame) {
        let pickle = PathBuf::from(frame.entry);
        frame.check.files += 1;
        let value = match crate::read_file(&pickle).and_then(|bytes| {
            dualpose_pickle::from_bytes(&bytes)
                .map_err(|e| DataError::format(&pickle, format!("not a readable pickle: {e}")))
        }) {
            Ok(v) => v,
            Err(e) => return frame.read_error(&e, ProblemKind::Unreadable),
        };
        let detections = match crate::nocs::parse_detections(value) {
            Ok(d) => d,
            Err(m) => return frame.problem(ProblemKind::MalformedMeta, &pickle, m),
        };
        let Some(image_path) = detections.image_path.clone().or_else(|| {
            detections
                .dict
                .get("image_path")
                .and_then(dualpose_pickle::Value::as_str)
                .map(str::to_string)
        }) else {
            return frame.problem(ProblemKind::MalformedMeta, &pickle, "no `image_path`");
        };
        let Some(prefix) = crate::nocs::find_frame(&self.split.root, &image_path) else {
            let message = format!(
                "image_path `{image_path}` names no frame under {}",
                self.split.root.display()
            );
            return frame.problem(ProblemKind::MissingEntry, &pickle, message);
        };
        let paths = FramePaths::new(&prefix);
        if !frame.present(&prefix, &[&paths.color, &paths.depth]) {
            return;
        }
        let color = frame.png(&paths.color, Expect::Color);
        let depth = frame.png(&paths.depth, Expect::Depth { sixteen_bit: false });
        let masks = (detections.width as u32, detections.height as u32);
        frame.same_size(
            &paths.color,
            color,
            &[(&paths.depth, dims(depth)), (&pickle, Some(masks))],
        );
    }

    fn ycb(&self, frame: &mut Frame, index: usize, models: &Path, posecnn: Option<&Path>) {
        let prefix = crate::ycb::find_frame(&self.split.root, frame.entry);
        let [color_path, depth_path, label_path, meta_path] = crate::ycb::frame_paths(&prefix);
        let images = [&color_path, &depth_path, &label_path];
        let Some(color) = frame.instance_images(&prefix, images, &[&meta_path]) else {
            return;
        };
        if meta_path.is_file() {
            self.ycb_meta(frame, &prefix, &meta_path, models);
        }
        if let (Some(folder), Some(size)) = (posecnn, color) {
            let path = crate::ycb::posecnn_path(&self.split.root, folder, index);
            frame.check.files += 1;
            let read = crate::mat::read_mat(&path).and_then(|_| {
                crate::ycb::read_posecnn(&path, size.width as usize, size.height as usize)
            });
            if let Err(e) = read {
                frame.read_error(&e, ProblemKind::MalformedMeta);
            }
        }
    }

    fn ycb_meta(&self, frame: &mut Frame, prefix: &Path, meta_path: &Path, models: &Path) {
        frame.check.files += 1;
        if let Err(e) = crate::mat::read_mat(meta_path) {
            return frame.read_error(&e, ProblemKind::Unreadable);
        }
        let meta = match crate::ycb::read_meta(meta_path) {
            Ok(m) => m,
            Err(e) => return frame.read_error(&e, ProblemKind::MalformedMeta),
        };
        if let Err(e) = crate::ycb::frame_intrinsics(&meta, frame.entry, prefix) {
            frame.problem(ProblemKind::MalformedMeta, meta_path, e.message());
        }
        for object in &meta.objects {
            let class = usize::from(object.class_index).checked_sub(1);
            let Some(name) = class.and_then(|c| self.classes.get(c)) else {
                if !self.classes.is_empty() {
                    let message = format!(
                        "class index {} beyond the {} classes",
                        object.class_index,
                        self.classes.len()
                    );
                    frame.problem(ProblemKind::MalformedMeta, meta_path, message);
                }
                continue;
            };
            let path = crate::ycb::model_points_path(&self.split.root, models, name);
            if let Some(message) =
                self.model(&path, || crate::ycb::read_points_xyz(&path).map(|_| ()))
            {
                frame.problem(ProblemKind::MissingModel, &path, message);
            }
        }
    }

    fn linemod(&self, frame: &mut Frame, segnet: bool) {
        let parsed = frame
            .entry
            .split_once('/')
            .and_then(|(o, f)| Some((o.parse::<u8>().ok()?, f.parse::<u32>().ok()?)));
        let Some((obj, frame_id)) = parsed else {
            let message = format!("`{}` is not <object 1-255>/<frame>", frame.entry);
            return frame.problem(ProblemKind::MissingEntry, &self.split.root, message);
        };
        let obj = u32::from(obj);
        let dir = crate::linemod::object_dir(&self.split.root, obj);
        let [color_path, depth_path, mask_path] =
            crate::linemod::frame_paths(&self.split.root, obj, frame_id, segnet);
        let images = [&color_path, &depth_path, &mask_path];
        if frame
            .instance_images(&dir.join(frame.entry), images, &[])
            .is_none()
        {
            return;
        }
        match self.linemod_ground_truth(obj) {
            Ok(gt) => {
                let annotated = gt
                    .get(&frame_id)
                    .is_some_and(|poses| poses.iter().any(|p| p.obj_id == obj));
                if !annotated {
                    let message = format!("frame {frame_id} has no annotation of object {obj}");
                    frame.problem(ProblemKind::MalformedMeta, &dir.join("gt.yml"), message);
                }
            }
            Err((kind, path, message)) => frame.problem(kind, &path, message),
        }
        let ply = crate::linemod::model_path(&self.split.root, obj);
        if let Some(message) = self.model(&ply, || crate::ply::read_ply_vertices(&ply).map(|_| ()))
        {
            frame.problem(ProblemKind::MissingModel, &ply, message);
        }
    }

    fn linemod_ground_truth(&self, obj: u32) -> GroundTruth {
        if let Ok(known) = self.ground_truth.lock()
            && let Some(found) = known.get(&obj)
        {
            return found.clone();
        }
        let path = crate::linemod::object_dir(&self.split.root, obj).join("gt.yml");
        let found = crate::linemod::read_gt(&path).map(Arc::new).map_err(|e| {
            let kind = kind_of_read(&e, ProblemKind::MalformedMeta);
            (kind, path.clone(), e.message())
        });
        if let Ok(mut known) = self.ground_truth.lock() {
            known.insert(obj, found.clone());
        }
        found
    }
}

/// The kind of a reader's error: a missing file, an I/O failure, or `format` for content that
/// does not parse.
fn kind_of_read(e: &DataError, format: ProblemKind) -> ProblemKind {
    match e {
        DataError::Missing { .. } => ProblemKind::MissingFile,
        DataError::Io { .. } | DataError::TooManyUnreadable { .. } => ProblemKind::Unreadable,
        DataError::Format { .. } => format,
    }
}

/// What a PNG of a frame must hold.
#[derive(Debug, Clone, Copy)]
enum Expect {
    /// 8-bit samples, 3 or 4 channels.
    Color,
    /// 16-bit grey (or, unless `sixteen_bit`, 8-bit 1, 3 or 4 channels: CAMERA's encoding).
    Depth {
        /// Only 16-bit grey is accepted (YCB-Video, LineMOD).
        sixteen_bit: bool,
    },
}

impl Expect {
    fn accepts(self, h: &PngHeader) -> Result<(), String> {
        let ok = match self {
            Self::Color => h.bit_depth == 8 && matches!(h.channels, 3 | 4),
            Self::Depth { sixteen_bit } => {
                (h.bit_depth == 16 && h.channels == 1)
                    || (!sixteen_bit && h.bit_depth == 8 && matches!(h.channels, 1 | 3 | 4))
            }
        };
        if ok {
            return Ok(());
        }
        let wanted = match self {
            Self::Color => "an 8-bit colour image",
            Self::Depth { sixteen_bit: true } => "a 16-bit single-channel depth image",
            Self::Depth { sixteen_bit: false } => "a 16-bit grey or 8-bit encoded depth image",
        };
        Err(format!(
            "{wanted} is expected, found {}-bit with {} channels",
            h.bit_depth, h.channels
        ))
    }
}

/// The frame being checked.
struct Frame<'e> {
    entry: &'e str,
    check: FrameCheck,
}

impl Frame<'_> {
    fn problem(&mut self, kind: ProblemKind, path: &Path, message: impl Into<String>) {
        self.check.problems.push(Problem {
            kind,
            frame: self.entry.to_string(),
            path: path.to_path_buf(),
            message: message.into(),
        });
    }

    /// A reader's error as a problem: `format` for content that does not parse.
    fn read_error(&mut self, e: &DataError, format: ProblemKind) {
        self.problem(kind_of_read(e, format), e.path(), e.message());
    }

    /// Whether any of the frame's files exist: none is a missing entry (reported once), some a
    /// missing file each.
    fn present(&mut self, prefix: &Path, required: &[&PathBuf]) -> bool {
        let missing: Vec<&PathBuf> = required.iter().copied().filter(|p| !p.is_file()).collect();
        if missing.len() == required.len() {
            let message = "the list names this frame but none of its files exist";
            self.problem(ProblemKind::MissingEntry, prefix, message);
            return false;
        }
        for path in missing {
            self.problem(ProblemKind::MissingFile, path, "missing file");
        }
        true
    }

    /// The colour, 16-bit depth and 8-bit label (or mask) images of an instance-level frame,
    /// with `others` of its files that must exist: `None` when none of them exists (a missing
    /// entry), else the colour image's header when it read.
    fn instance_images(
        &mut self,
        prefix: &Path,
        [color_path, depth_path, label_path]: [&PathBuf; 3],
        others: &[&PathBuf],
    ) -> Option<Option<PngHeader>> {
        let mut required = vec![color_path, depth_path, label_path];
        required.extend_from_slice(others);
        if !self.present(prefix, &required) {
            return None;
        }
        let color = self.png(color_path, Expect::Color);
        let depth = self.png(depth_path, Expect::Depth { sixteen_bit: true });
        let label = self.decoded(label_path, crate::png_io::read_png);
        let label_size = label.map(|l| (l.width, l.height));
        let others = [(depth_path, dims(depth)), (label_path, label_size)];
        self.same_size(color_path, color, &others);
        Some(color)
    }

    /// The header of an existing PNG whose chunks are whole (counted as opened); `None` when the
    /// file is absent or a problem was noted.
    fn inspected(&mut self, path: &Path) -> Option<PngHeader> {
        if !path.is_file() {
            return None;
        }
        self.check.files += 1;
        let bytes = match crate::read_file(path) {
            Ok(b) => b,
            Err(e) => {
                self.read_error(&e, ProblemKind::Unreadable);
                return None;
            }
        };
        match inspect_png(&bytes) {
            Ok(h) => Some(h),
            Err(PngDefect::Truncated(m)) => {
                self.problem(ProblemKind::Truncated, path, m);
                None
            }
            Err(PngDefect::Corrupt(m)) => {
                self.problem(ProblemKind::Unreadable, path, m);
                None
            }
        }
    }

    /// The header of an existing PNG whose chunks are whole and whose samples are `expect`ed.
    fn png(&mut self, path: &Path, expect: Expect) -> Option<PngHeader> {
        let header = self.inspected(path)?;
        if let Err(m) = expect.accepts(&header) {
            self.problem(ProblemKind::Unreadable, path, m);
            return None;
        }
        Some(header)
    }

    /// An existing PNG decoded in full by `read`, after its structure is checked.
    fn decoded<T>(
        &mut self,
        path: &Path,
        read: impl FnOnce(&Path) -> Result<T, DataError>,
    ) -> Option<T> {
        self.inspected(path)?;
        match read(path) {
            Ok(value) => Some(value),
            Err(e) => {
                self.read_error(&e, ProblemKind::Unreadable);
                None
            }
        }
    }

    /// Each of `others` (when it read) against the reference image's size.
    fn same_size(
        &mut self,
        reference: &Path,
        size: Option<PngHeader>,
        others: &[(&PathBuf, Option<(u32, u32)>)],
    ) {
        let Some(size) = size.map(|h| (h.width, h.height)) else {
            return;
        };
        for (path, other) in others {
            if let Some(other) = *other
                && other != size
            {
                let message = format!(
                    "{}x{}, but {} is {}x{}",
                    other.0,
                    other.1,
                    reference.display(),
                    size.0,
                    size.1
                );
                self.problem(ProblemKind::SizeMismatch, path, message);
            }
        }
    }
}

/// The size of a PNG that read.
fn dims(header: Option<PngHeader>) -> Option<(u32, u32)> {
    header.map(|h| (h.width, h.height))
}
