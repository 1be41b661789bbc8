//! The NOCS categories.

pub use dualpose_geometry::datasets::nocs::CLASS_NAMES as NOCS_CLASSES;

/// The evaluated class ids, 1 to 6.
pub const EVALUATED_CLASS_IDS: [i64; 6] = [1, 2, 3, 4, 5, 6];

/// NOCS class id of mugs (symmetric only when the handle is hidden).
pub const MUG: i64 = dualpose_geometry::datasets::nocs::MUG as i64;

/// The name of a class id, or `None` outside 0..=6.
pub fn class_name(id: i64) -> Option<&'static str> {
    usize::try_from(id)
        .ok()
        .and_then(|i| NOCS_CLASSES.get(i).copied())
}

pub use dualpose_geometry::datasets::nocs::is_symmetric_class;

/// Whether the evaluators treat an object as symmetric about y: bottle, bowl, can, and mugs whose
/// handle is not visible.
pub fn treated_as_symmetric(id: i64, handle_visible: bool) -> bool {
    is_symmetric_class(id) || (id == MUG && !handle_visible)
}
