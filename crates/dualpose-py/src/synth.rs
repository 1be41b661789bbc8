//! The dataset generator from Python, with the settings of `dualpose synth` and
//! `[data.synthesize]` (the same struct, so unknown or invalid keys are refused by name).

use dualpose_synth::{Generated, SynthConfig, SynthSettings, generate_style};
use pyo3::prelude::*;

use crate::errors;
use crate::progress::Shown;

pub fn register(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_function(wrap_pyfunction!(synth, module)?)?;
    Ok(())
}

/// Generates a dataset from `settings` (the JSON of `[data.synthesize]`'s keys, `root`
/// included): the summary as JSON.
#[pyfunction]
#[pyo3(signature = (settings, progress=None))]
fn synth(py: Python<'_>, settings: &str, progress: Option<&Bound<'_, PyAny>>) -> PyResult<String> {
    let settings: SynthSettings =
        serde_json::from_str(settings).map_err(|e| errors::value(e.to_string()))?;
    if settings.root.as_os_str().is_empty() {
        return Err(errors::value("out: an output folder is required"));
    }
    let shown = Shown::of(progress)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let config = SynthConfig::from_settings(&settings, cores);
    let generated = py.detach(|| {
        let task = shown.progress().task("synth", "images");
        let report = |done: usize, total: usize| task.update(done, total, "");
        generate_style(settings.style, &config, &settings.root, &report)
    });
    let generated = generated.map_err(errors::synth)?;
    let json = match &generated {
        Generated::Nocs(summary) => serde_json::to_string(summary),
        Generated::Instance(summary) => serde_json::to_string(summary),
    };
    json.map_err(|e| errors::value(e.to_string()))
}
