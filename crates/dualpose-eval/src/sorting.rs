//! Orderings with NumPy's NaN placement and this crate's fixed tie rule.

use std::cmp::Ordering;

/// NumPy's ascending order: NaN after every number.
fn numpy_cmp(a: f64, b: f64) -> Ordering {
    match (a.is_nan(), b.is_nan()) {
        (true, true) => Ordering::Equal,
        (true, false) => Ordering::Greater,
        (false, true) => Ordering::Less,
        _ => a.partial_cmp(&b).unwrap_or(Ordering::Equal),
    }
}

/// `argsort(values)` (stable, ascending, NaN last).
pub(crate) fn argsort_ascending(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&i, &j| numpy_cmp(values[i], values[j]));
    order
}

/// `argsort(values)[::-1]`: descending, NaN first, ties in descending index order.
pub(crate) fn argsort_descending(values: &[f64]) -> Vec<usize> {
    let mut order = argsort_ascending(values);
    order.reverse();
    order
}
