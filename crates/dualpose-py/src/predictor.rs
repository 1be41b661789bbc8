//! A trained model from Python: `dualpose infer` on arrays. Loading resolves the checkpoint and
//! its settings as the command does; refinement and the second stage load on their first use,
//! so one loaded model serves every kind of estimate.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use dualpose_geometry::camera::Intrinsics;
use dualpose_train::backend::Backend;
use dualpose_train::infer::{FrameInput, FramePredictor, SettingsSource, infer_frame};
use dualpose_train::{Config, predict};
use numpy::{PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;

use crate::progress::Shown;
use crate::{errors, frames};

/// A loaded checkpoint ([`FramePredictor`]) and its backend.
struct Loaded {
    predictor: FramePredictor,
    backend: Backend,
}

/// A trained model (DualPoseNet or VI-Net, as its checkpoint records), ready to predict the
/// masked objects of RGB-D frames.
#[pyclass(frozen, module = "dualpose._native")]
pub struct Predictor {
    // Boxed: the loaded model holds over-aligned values (64 bytes), which a Python object's
    // memory does not guarantee.
    loaded: Mutex<Box<Loaded>>,
}

fn lock(predictor: &Predictor) -> PyResult<std::sync::MutexGuard<'_, Box<Loaded>>> {
    predictor
        .loaded
        .lock()
        .map_err(|_| errors::value("the predictor failed in an earlier call; load it again"))
}

/// The compiled backend called `name` and its device.
pub(crate) fn backend_device(name: &str) -> PyResult<(Backend, dualpose_train::backend::Device)> {
    let backend: Backend = name
        .parse()
        .map_err(|e| errors::value(format!("backend: {e}")))?;
    let device = backend
        .device()
        .map_err(|e| errors::value(format!("backend {}: {e}", backend.name())))?;
    Ok((backend, device))
}

impl Loaded {
    fn open(
        checkpoint: &Path,
        backend: &str,
        config: Option<&Path>,
        sets: &[String],
    ) -> PyResult<Self> {
        let (backend, device) = backend_device(backend)?;
        let config = config
            .map(|path| Config::load(path, sets))
            .transpose()
            .map_err(errors::train)?;
        let predictor =
            FramePredictor::open(checkpoint, config.as_ref(), &device).map_err(errors::train)?;
        Ok(Self { predictor, backend })
    }

    /// Loads what `refine` and `iterative` need and have not been loaded yet.
    fn prepare(&mut self, refine: bool, iterative: bool) -> PyResult<()> {
        self.predictor
            .prepare(
                refine.then_some("refine=True (the refined learning of pose consistency)"),
                iterative.then_some("iterative=True (the second stage)"),
            )
            .map_err(errors::train)
    }
}

/// The frame of one `predict` call, read from its arrays.
pub(crate) struct Arrays {
    pub(crate) color: dualpose_data::nocs::RgbImage,
    pub(crate) depth: dualpose_data::nocs::DepthMap,
    pub(crate) mask: dualpose_data::nocs::InstanceMask,
    pub(crate) intrinsics: Intrinsics,
}

impl Arrays {
    pub(crate) fn read(
        color: &PyReadonlyArray3<'_, u8>,
        depth: &PyReadonlyArray2<'_, f64>,
        mask: &PyReadonlyArray2<'_, u8>,
        (fx, fy, cx, cy): (f64, f64, f64, f64),
        depth_scale: f64,
    ) -> PyResult<Self> {
        let intrinsics = Intrinsics { fx, fy, cx, cy };
        if !intrinsics.is_valid() {
            return Err(errors::value(format!(
                "intrinsics: ({fx}, {fy}, {cx}, {cy}) is not a camera (finite, positive focal lengths)"
            )));
        }
        Ok(Self {
            color: frames::color_image(color)?,
            depth: frames::depth_map(depth, depth_scale)?,
            mask: frames::instance_mask(mask)?,
            intrinsics,
        })
    }
}

impl Loaded {
    /// `dualpose infer` on the frame: the objects as its JSON, with the estimates asked for;
    /// writes the overlay PNG when `overlay` is given.
    fn infer(
        &mut self,
        frame: &Arrays,
        classes: Vec<(u8, u8)>,
        (refine, iterative): (bool, bool),
        overlay: Option<&Path>,
        shown: &Shown,
    ) -> PyResult<String> {
        self.prepare(refine, iterative)?;
        // What this call does not ask for stays loaded but out of the predictor's way.
        let (refiner, second) = match &mut self.predictor.model {
            predict::LoadedModel::DualPoseNet(p, _) => (
                p.refiner.take_if(|_| !refine),
                p.second.take_if(|_| !iterative),
            ),
            predict::LoadedModel::VINet(_) => (None, None),
        };
        let input = FrameInput {
            color: &frame.color,
            depth: &frame.depth,
            mask: &frame.mask,
            depth_path: Path::new("`depth`"),
            mask_path: Path::new("`mask`"),
            classes,
            class_names: &self.predictor.class_names,
            intrinsics: frame.intrinsics,
        };
        let inference = infer_frame(&input, self.predictor.model.estimator(), shown.progress());
        if let predict::LoadedModel::DualPoseNet(p, _) = &mut self.predictor.model {
            if refiner.is_some() {
                p.refiner = refiner;
            }
            if second.is_some() {
                p.second = second;
            }
        }
        let inference = inference.map_err(errors::train)?;
        if let Some(path) = overlay {
            inference
                .overlay
                .save_png(path)
                .map_err(|e| errors::value(format!("overlay {}: {e}", path.display())))?;
        }
        serde_json::to_string(&inference.objects).map_err(|e| errors::value(e.to_string()))
    }
}

#[pymethods]
impl Predictor {
    /// Loads a checkpoint folder, its `model.bpk` or a run folder (its newest checkpoint) on
    /// `backend`, with the settings of `config` (and its `overrides`), else of the run folder's
    /// `config.toml`, else the defaults.
    #[staticmethod]
    #[pyo3(signature = (checkpoint, backend, config=None, overrides=Vec::new()))]
    fn load(
        py: Python<'_>,
        checkpoint: PathBuf,
        backend: &str,
        config: Option<PathBuf>,
        overrides: Vec<String>,
    ) -> PyResult<Self> {
        let backend = backend.to_string();
        let loaded =
            py.detach(|| Loaded::open(&checkpoint, &backend, config.as_deref(), &overrides))?;
        Ok(Self {
            loaded: Mutex::new(Box::new(loaded)),
        })
    }

    /// Predicts the masked objects of one frame: the JSON of `dualpose infer`.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (color, depth, mask, intrinsics, classes, refine, iterative, depth_scale, overlay=None, progress=None))]
    fn predict(
        &self,
        py: Python<'_>,
        color: PyReadonlyArray3<'_, u8>,
        depth: PyReadonlyArray2<'_, f64>,
        mask: PyReadonlyArray2<'_, u8>,
        intrinsics: (f64, f64, f64, f64),
        classes: Vec<(u8, u8)>,
        refine: bool,
        iterative: bool,
        depth_scale: f64,
        overlay: Option<PathBuf>,
        progress: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<String> {
        let frame = Arrays::read(&color, &depth, &mask, intrinsics, depth_scale)?;
        let shown = Shown::of(progress)?;
        py.detach(|| {
            lock(self)?.infer(
                &frame,
                classes,
                (refine, iterative),
                overlay.as_deref(),
                &shown,
            )
        })
    }

    /// The run's classes as `(class id, name)` pairs: NOCS's categories, or its YCB-Video or
    /// LineMOD objects.
    #[getter]
    fn class_names(&self) -> PyResult<Vec<(u8, String)>> {
        Ok(lock(self)?.predictor.class_names.clone())
    }

    /// The checkpoint folder loaded.
    #[getter]
    fn checkpoint(&self) -> PyResult<PathBuf> {
        Ok(lock(self)?.predictor.dir.clone())
    }

    /// The backend it runs on.
    #[getter]
    fn backend(&self) -> PyResult<&'static str> {
        Ok(lock(self)?.backend.name())
    }

    /// Where the inference settings came from: the configuration given, the run folder's
    /// `config.toml` (its path) or the defaults.
    #[getter]
    fn settings_source(&self) -> PyResult<String> {
        Ok(match &lock(self)?.predictor.settings.source {
            SettingsSource::Given => "given".to_string(),
            SettingsSource::RunFolder(path) => path.display().to_string(),
            SettingsSource::Defaults => "defaults".to_string(),
        })
    }

    fn __repr__(&self) -> PyResult<String> {
        let loaded = lock(self)?;
        Ok(format!(
            "Predictor({:?}, backend={:?})",
            loaded.predictor.dir.display().to_string(),
            loaded.backend.name()
        ))
    }
}
