//! Colour adjustments of an instance's colours (RGB in `[0, 1]`), as the official training
//! code applies them: torchvision's `ColorJitter` ([`ColourJitter`]) and the HSV conversions
//! they and VI-Net's synthetic-image noise use.
//!
//! Differences from torchvision, which works on the image: the contrast's mean grey is the
//! instance's colours'; values stay in floating point between the operations (PIL rounds to 8
//! bits after each).

use rand::Rng;
use rand::seq::SliceRandom;

/// ITU-R 601 luma, PIL's `convert("L")`.
fn grey(c: &[f32; 3]) -> f32 {
    0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]
}

fn blend(c: &[f32; 3], other: [f32; 3], factor: f32) -> [f32; 3] {
    std::array::from_fn(|k| (other[k] + factor * (c[k] - other[k])).clamp(0.0, 1.0))
}

/// torchvision's `ColorJitter`: brightness, contrast and saturation factors drawn from
/// `[1 - x, 1 + x]` and a hue turn from `[-hue, hue]` (of a full turn), once per instance, and
/// applied in a random order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourJitter {
    /// Brightness: blend with black by a factor in `[1 - b, 1 + b]`.
    pub brightness: f64,
    /// Contrast: blend with the mean grey by a factor in `[1 - c, 1 + c]`.
    pub contrast: f64,
    /// Saturation: blend with each colour's grey by a factor in `[1 - s, 1 + s]`.
    pub saturation: f64,
    /// Hue: a turn in `[-h, h]` of the colour wheel.
    pub hue: f64,
}

impl ColourJitter {
    /// `ColorJitter(0.2, 0.2, 0.2, 0.05)`: DenseFusion's training jitter
    /// (`datasets/ycb/dataset.py`, `datasets/linemod/dataset.py`) and VI-Net's.
    pub const OFFICIAL: Self = Self {
        brightness: 0.2,
        contrast: 0.2,
        saturation: 0.2,
        hue: 0.05,
    };

    /// Jitters `colours` (RGB in `[0, 1]`, one instance's) in place. The contrast's mean grey is
    /// the mean over `colours` (torchvision takes the whole image's).
    pub fn apply<R: Rng + ?Sized>(&self, colours: &mut [[f32; 3]], rng: &mut R) {
        let mut order = [0usize, 1, 2, 3];
        order.shuffle(rng);
        let factor = |x: f64| ((1.0 - x) as f32)..=((1.0 + x) as f32);
        let brightness = rng.random_range(factor(self.brightness));
        let contrast = rng.random_range(factor(self.contrast));
        let saturation = rng.random_range(factor(self.saturation));
        let hue = rng.random_range((-self.hue as f32)..=(self.hue as f32));
        for step in order {
            match step {
                0 => colours
                    .iter_mut()
                    .for_each(|c| *c = blend(c, [0.0; 3], brightness)),
                1 => {
                    let mean = colours.iter().map(grey).sum::<f32>() / colours.len().max(1) as f32;
                    colours
                        .iter_mut()
                        .for_each(|c| *c = blend(c, [mean; 3], contrast));
                }
                2 => colours.iter_mut().for_each(|c| {
                    let g = grey(c);
                    *c = blend(c, [g; 3], saturation);
                }),
                _ => colours.iter_mut().for_each(|c| {
                    let (h, s, v) = to_hsv(c);
                    *c = from_hsv((h + hue).rem_euclid(1.0), s, v);
                }),
            }
        }
    }
}

/// RGB in `[0, 1]` to hue, saturation and value in `[0, 1]`.
pub fn to_hsv(c: &[f32; 3]) -> (f32, f32, f32) {
    let [r, g, b] = *c;
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let s = if max > 0.0 { delta / max } else { 0.0 };
    if delta <= 0.0 {
        return (0.0, s, max);
    }
    let h = if max == r {
        ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        (b - r) / delta + 2.0
    } else {
        (r - g) / delta + 4.0
    };
    (h / 6.0, s, max)
}

/// Hue, saturation and value in `[0, 1]` to RGB.
pub fn from_hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h6 = (h * 6.0).rem_euclid(6.0);
    let sector = h6.floor();
    let f = h6 - sector;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match sector as u8 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn hsv_round_trips() {
        for c in [
            [0.2, 0.5, 0.9],
            [1.0, 0.0, 0.0],
            [0.3, 0.3, 0.3],
            [0.9, 0.8, 0.1],
        ] {
            let (h, s, v) = to_hsv(&c);
            let back = from_hsv(h, s, v);
            for k in 0..3 {
                assert!((back[k] - c[k]).abs() < 1e-5, "{c:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn the_official_jitter_stays_in_range_repeats_and_keeps_greys_grey() {
        let original: Vec<[f32; 3]> = (0..50)
            .map(|i| [i as f32 / 50.0, 0.5, 1.0 - i as f32 / 50.0])
            .collect();
        let run = |seed: u64| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut colours = original.clone();
            ColourJitter::OFFICIAL.apply(&mut colours, &mut rng);
            colours
        };
        assert_eq!(run(3), run(3), "the same draws for the same seed");
        assert_ne!(run(3), run(4));
        assert!(run(5).iter().flatten().all(|v| (0.0..=1.0).contains(v)));
        // A grey stays grey (saturation and hue cannot colour it), and brightness and contrast
        // move it by at most their factors.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        for _ in 0..20 {
            let mut grey = vec![[0.5f32; 3]; 4];
            ColourJitter::OFFICIAL.apply(&mut grey, &mut rng);
            for c in &grey {
                assert!(
                    (c[0] - c[1]).abs() < 1e-5 && (c[1] - c[2]).abs() < 1e-5,
                    "{c:?}"
                );
                assert!(
                    (0.5 * 0.8 - 1e-5..=0.5 * 1.2 + 1e-5).contains(&c[0]),
                    "{c:?}"
                );
            }
        }
    }
}
