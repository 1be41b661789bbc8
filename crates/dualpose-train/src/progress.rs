//! How long tasks report: the library calls a [`Progress`], the caller decides how to show it
//! (the `dualpose` binary draws `indicatif` bars; tests pass [`Quiet`]).

/// One running task (generating images, preparing a cache, training, evaluating).
pub trait Task: Sync {
    /// `done` of `total` units are finished; `message` describes the latest state (losses, rates).
    fn update(&self, done: usize, total: usize, message: &str);
}

/// Receives the tasks and notes of a library call.
pub trait Progress: Sync {
    /// Starts a task named `label` that counts `unit`s ("images", "steps").
    fn task(&self, label: &str, unit: &str) -> Box<dyn Task + '_>;
    /// A line of information for the user (what is being resumed, a summary, a warning).
    fn note(&self, line: &str);
}

/// Shows nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Quiet;

impl Task for Quiet {
    fn update(&self, _: usize, _: usize, _: &str) {}
}

impl Progress for Quiet {
    fn task(&self, _: &str, _: &str) -> Box<dyn Task + '_> {
        Box::new(Quiet)
    }

    fn note(&self, _: &str) {}
}

#[cfg(feature = "bars")]
mod bars;
#[cfg(feature = "bars")]
pub use bars::Bars;
