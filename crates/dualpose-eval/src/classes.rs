//! The NOCS categories as the evaluation scores them (their facts are the dataset catalogue's,
//! [`dualpose_geometry::datasets`]).

use dualpose_geometry::datasets::{Dataset, nocs};

/// The evaluated class ids, 1 to 6.
pub const EVALUATED_CLASS_IDS: [i64; 6] = [1, 2, 3, 4, 5, 6];

/// Whether the evaluators treat an object as symmetric about y: bottle, bowl, can, and mugs whose
/// handle is not visible.
pub fn treated_as_symmetric(id: i64, handle_visible: bool) -> bool {
    let symmetric = u32::try_from(id).is_ok_and(|label| Dataset::Nocs.is_symmetric(label));
    symmetric || (id == i64::from(nocs::MUG) && !handle_visible)
}
