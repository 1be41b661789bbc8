//! A static 3-d tree for exact nearest-neighbour queries.

/// A k-d tree over 3-d points (built once, queried many times).
#[derive(Debug, Clone)]
pub struct KdTree {
    /// Points reordered so that every subtree is a contiguous range, split at its median.
    points: Vec<[f64; 3]>,
}

impl KdTree {
    /// Builds the tree (O(n log^2 n)).
    pub fn new(mut points: Vec<[f64; 3]>) -> Self {
        build(&mut points, 0);
        Self { points }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the tree is empty.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Euclidean distance from `query` to its nearest point (infinity for an empty tree).
    pub fn nearest_distance(&self, query: &[f64; 3]) -> f64 {
        let mut best = f64::INFINITY;
        search(&self.points, 0, query, &mut best);
        best.sqrt()
    }
}

fn build(points: &mut [[f64; 3]], axis: usize) {
    if points.len() <= 1 {
        return;
    }
    let mid = points.len() / 2;
    points.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
    let (left, right) = points.split_at_mut(mid);
    build(left, (axis + 1) % 3);
    build(&mut right[1..], (axis + 1) % 3);
}

fn squared_distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]) * (a[k] - b[k])).sum()
}

fn search(points: &[[f64; 3]], axis: usize, query: &[f64; 3], best: &mut f64) {
    if points.is_empty() {
        return;
    }
    let mid = points.len() / 2;
    let pivot = &points[mid];
    let d = squared_distance(pivot, query);
    if d < *best {
        *best = d;
    }
    let delta = query[axis] - pivot[axis];
    let (near, far) = if delta < 0.0 {
        (&points[..mid], &points[mid + 1..])
    } else {
        (&points[mid + 1..], &points[..mid])
    };
    let next = (axis + 1) % 3;
    search(near, next, query, best);
    if delta * delta < *best {
        search(far, next, query, best);
    }
}
