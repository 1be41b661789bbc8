//! Progress of long calls as Python asks for it: nothing (the default), the command line's bars
//! on stderr, or a Python callable `callback(label, done, total, message)` called with the GIL.

use dualpose_train::progress::Bars;
use dualpose_train::progress::{Progress, Quiet, Task};
use pyo3::prelude::*;
use pyo3::types::PyBool;

use crate::errors;

/// What a call shows.
pub enum Shown {
    /// Nothing.
    Quiet(Quiet),
    /// `indicatif` bars (plain lines when stderr is not a terminal).
    Bars(Bars),
    /// A Python callable.
    Callback(Py<PyAny>),
}

impl Shown {
    /// `None` or `False`: nothing; `True`: bars; a callable: the callback.
    pub fn of(progress: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let Some(progress) = progress else {
            return Ok(Self::Quiet(Quiet));
        };
        if progress.is_none() {
            return Ok(Self::Quiet(Quiet));
        }
        if let Ok(flag) = progress.cast::<PyBool>() {
            return Ok(if flag.is_true() {
                Self::Bars(Bars::notes_on_stderr())
            } else {
                Self::Quiet(Quiet)
            });
        }
        if progress.is_callable() {
            return Ok(Self::Callback(progress.clone().unbind()));
        }
        Err(errors::value(format!(
            "progress: expected a bool or a callable(label, done, total, message), got {}",
            progress.get_type().name()?
        )))
    }

    /// The library-facing view.
    pub fn progress(&self) -> &dyn Progress {
        self
    }
}

impl Progress for Shown {
    fn task(&self, label: &str, unit: &str) -> Box<dyn Task + '_> {
        match self {
            Self::Quiet(q) => q.task(label, unit),
            Self::Bars(b) => b.task(label, unit),
            Self::Callback(callback) => Box::new(CallbackTask {
                callback,
                label: label.to_string(),
            }),
        }
    }

    fn note(&self, line: &str) {
        match self {
            Self::Quiet(_) => {}
            Self::Bars(b) => b.note(line),
            Self::Callback(callback) => call(callback, ("note", 0, 0, line)),
        }
    }
}

struct CallbackTask<'a> {
    callback: &'a Py<PyAny>,
    label: String,
}

impl Task for CallbackTask<'_> {
    fn update(&self, done: usize, total: usize, message: &str) {
        call(self.callback, (self.label.as_str(), done, total, message));
    }
}

/// Calls the callback with the GIL; an exception it raises is printed, not propagated (the
/// library call goes on).
fn call(callback: &Py<PyAny>, args: (&str, usize, usize, &str)) {
    Python::attach(|py| {
        if let Err(error) = callback.call1(py, args) {
            error.print(py);
        }
    });
}
