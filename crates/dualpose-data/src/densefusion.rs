//! DenseFusion's test-time crops (`datasets/linemod/dataset.py` in `eval` mode,
//! `tools/eval_ycb.py`): the points of an object are taken from its mask's pixels inside a box,
//! each side of the box rounded up to one of DenseFusion's crop sizes (a multiple of 40 pixels)
//! about its centre and shifted inside the image (`get_bbox`).
//!
//! - LineMOD with SegNet masks: the box of the mask's largest blob (`mask_to_bbox`: the
//!   8-connected component whose bounding rectangle has the largest area), so a stray blob of a
//!   false segmentation elsewhere in the frame is left out, while pixels of another blob inside
//!   the box stay ([`keep_largest_blob_box`]).
//! - YCB-Video with PoseCNN: the box of the detection's roi ([`roi_box`]).

use std::collections::VecDeque;

/// A pixel rectangle: columns `x..x + w`, rows `y..y + h`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// First column.
    pub x: usize,
    /// First row.
    pub y: usize,
    /// Columns.
    pub w: usize,
    /// Rows.
    pub h: usize,
}

/// DenseFusion's crop sizes: a span strictly between two of these becomes the larger one.
const BORDERS: [i64; 18] = [
    -1, 40, 80, 120, 160, 200, 240, 280, 320, 360, 400, 440, 480, 520, 560, 600, 640, 680,
];

/// The bounding rectangle of the 8-connected blob of `mask` (row-major, `width` columns) whose
/// rectangle has the largest area; the first such blob in scan order on a tie; `None` for an
/// empty mask.
pub fn largest_blob_rect(mask: &[bool], width: usize) -> Option<Rect> {
    let height = mask.len().checked_div(width)?;
    let mut seen = vec![false; mask.len()];
    let mut best: Option<Rect> = None;
    let mut queue = VecDeque::new();
    for start in 0..mask.len() {
        if !mask[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        queue.push_back(start);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        while let Some(i) = queue.pop_front() {
            let (x, y) = (i % width, i / width);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            for ny in y.saturating_sub(1)..=(y + 1).min(height - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(width - 1) {
                    let j = ny * width + nx;
                    if mask[j] && !seen[j] {
                        seen[j] = true;
                        queue.push_back(j);
                    }
                }
            }
        }
        let rect = Rect {
            x: x0,
            y: y0,
            w: x1 - x0 + 1,
            h: y1 - y0 + 1,
        };
        if best.is_none_or(|b| rect.w * rect.h > b.w * b.h) {
            best = Some(rect);
        }
    }
    best
}

/// A box of rows `top..bottom` and columns `left..right` (exclusive ends).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    /// First row.
    pub top: usize,
    /// End row (exclusive).
    pub bottom: usize,
    /// First column.
    pub left: usize,
    /// End column (exclusive).
    pub right: usize,
}

impl PixelBox {
    /// Whether pixel (`x`, `y`) lies inside.
    pub fn contains(&self, x: usize, y: usize) -> bool {
        (self.top..self.bottom).contains(&y) && (self.left..self.right).contains(&x)
    }
}

/// The core of DenseFusion's `get_bbox`: rows `rmin..rmax` and columns `cmin..cmax` grown to
/// the crop sizes about their centres and shifted inside a `width` x `height` image; a box
/// larger than the image is cut to it.
fn grow(rows: (i64, i64), cols: (i64, i64), width: usize, height: usize) -> PixelBox {
    let grown = |span: i64| {
        BORDERS
            .windows(2)
            .find(|b| span > b[0] && span < b[1])
            .map_or(span, |b| b[1])
    };
    let place = |(low, high): (i64, i64), size: usize| {
        let size = size as i64;
        let span = grown(high - low);
        let centre = (low + high) / 2;
        let (mut a, mut b) = (centre - span / 2, centre + span / 2);
        if a < 0 {
            b -= a;
            a = 0;
        }
        if b > size {
            a -= b - size;
            b = size;
        }
        (a.max(0) as usize, b.clamp(0, size) as usize)
    };
    let (top, bottom) = place(rows, height);
    let (left, right) = place(cols, width);
    PixelBox {
        top,
        bottom,
        left,
        right,
    }
}

/// LineMOD's box of a blob's rectangle (`get_bbox` of `dataset.py`, whose image size, hard-coded
/// there as 640 x 480, is the frame's here).
pub fn crop_box(rect: Rect, width: usize, height: usize) -> PixelBox {
    let (w, h) = (width as i64, height as i64);
    let rows = (rect.y as i64, ((rect.y + rect.h) as i64).min(h - 1));
    let cols = (rect.x as i64, ((rect.x + rect.w) as i64).min(w - 1));
    grow(rows, cols, width, height)
}

/// YCB-Video's box of a PoseCNN roi `[x1, y1, x2, y2]` (`get_bbox` of `eval_ycb.py`: the roi
/// shrunk by a pixel on each side, then grown); `None` for a coordinate that is not finite.
pub fn roi_box(roi: [f64; 4], width: usize, height: usize) -> Option<PixelBox> {
    if roi.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let [x1, y1, x2, y2] = roi.map(|v| v.trunc() as i64);
    Some(grow((y1 + 1, y2 - 1), (x1 + 1, x2 - 1), width, height))
}

/// Clears every pixel of `mask` (row-major, `width` columns) outside `area`.
pub fn keep_inside(mask: &mut [bool], width: usize, area: PixelBox) {
    for (i, m) in mask.iter_mut().enumerate() {
        if !area.contains(i % width, i / width) {
            *m = false;
        }
    }
}

/// Clears every pixel of `mask` (row-major, `width` columns) outside DenseFusion's crop box of
/// its largest blob; an empty mask stays empty.
pub fn keep_largest_blob_box(mask: &mut [bool], width: usize) {
    let Some(rect) = largest_blob_rect(mask, width) else {
        return;
    };
    let height = mask.len() / width;
    keep_inside(mask, width, crop_box(rect, width, height));
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 640;
    const H: usize = 480;

    fn xywh(x: usize, y: usize, w: usize, h: usize) -> Rect {
        Rect { x, y, w, h }
    }

    fn boxed(top: usize, bottom: usize, left: usize, right: usize) -> PixelBox {
        PixelBox {
            top,
            bottom,
            left,
            right,
        }
    }

    fn fill(mask: &mut [bool], rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) {
        for y in rows {
            for x in cols.clone() {
                mask[y * W + x] = true;
            }
        }
    }

    #[test]
    fn the_largest_blob_is_the_largest_rectangle_not_the_most_pixels() {
        let mut mask = vec![false; W * H];
        // A filled 41 x 41 square: 1,681 pixels and a 1,681-pixel rectangle.
        fill(&mut mask, 300..341, 400..441);
        // A diagonal line of 60 pixels (8-connected, one blob) with a 3,600-pixel rectangle.
        for k in 0..60 {
            mask[(50 + k) * W + 50 + k] = true;
        }
        let rect = largest_blob_rect(&mask, W).expect("blobs");
        assert_eq!(rect, xywh(50, 50, 60, 60));
        assert_eq!(largest_blob_rect(&vec![false; W * H], W), None);
    }

    #[test]
    fn a_two_blob_mask_keeps_the_box_of_the_larger_blob() {
        let mut mask = vec![false; W * H];
        // The object: 41 x 41 pixels at rows 300..341, columns 400..441.
        fill(&mut mask, 300..341, 400..441);
        // A false blob far away, and a pixel near the object but not touching it.
        fill(&mut mask, 100..110, 100..150);
        mask[285 * W + 410] = true;
        let rect = largest_blob_rect(&mask, W).expect("blobs");
        assert_eq!(rect, xywh(400, 300, 41, 41));
        // Spans 41 (rows 300..341, columns 400..441) round up to 80 about the centres 320 and
        // 420 (DenseFusion's `int((rmin + rmax) / 2)`).
        assert_eq!(crop_box(rect, W, H), boxed(280, 360, 380, 460));
        keep_largest_blob_box(&mut mask, W);
        assert_eq!(mask.iter().filter(|&&m| m).count(), 41 * 41 + 1);
        assert!(mask[285 * W + 410], "inside the grown box: kept");
        assert!(!mask[105 * W + 120], "the far blob is cleared");
    }

    #[test]
    fn the_box_is_shifted_inside_the_image() {
        // A 50-pixel blob at the top-left corner: its 80-pixel box starts at 0.
        let rect = xywh(0, 0, 50, 50);
        assert_eq!(crop_box(rect, W, H), boxed(0, 80, 0, 80));
        // At the bottom-right corner the box ends at the image's edge.
        let rect = xywh(W - 50, H - 50, 50, 50);
        assert_eq!(crop_box(rect, W, H), boxed(H - 80, H, W - 80, W));
        // A span of exactly 40 stays 40.
        let rect = xywh(100, 100, 40, 40);
        assert_eq!(crop_box(rect, W, H), boxed(100, 140, 100, 140));
    }

    /// `eval_ycb.py`'s box of a roi: x 100.7..180.2, y 50.1..90.9 becomes rows 51..89 and
    /// columns 101..179 (int + 1, int - 1), spans 38 and 78, grown to 40 and 80 about the
    /// centres 70 and 140.
    #[test]
    fn a_posecnn_roi_gives_densefusions_box() {
        let area = roi_box([100.7, 50.1, 180.2, 90.9], W, H).expect("finite");
        assert_eq!(area, boxed(50, 90, 100, 180));
        assert_eq!(roi_box([f64::NAN, 0.0, 1.0, 1.0], W, H), None);
        let mut mask = vec![true; W * H];
        keep_inside(&mut mask, W, area);
        assert_eq!(mask.iter().filter(|&&m| m).count(), 40 * 80);
    }
}
