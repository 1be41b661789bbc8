//! VI-Net's colour handling of a training instance, on its points' colours in `[0, 1]`: the
//! official torchvision `ColorJitter(0.2, 0.2, 0.2, 0.05)` and the per-pixel parts of
//! `rgb_add_noise`.
//!
//! Differences from the official code, which works on the image crop: the contrast's mean grey
//! is the instance's points' (the crop's background is not in the cache); the sharpening and the
//! two blurs of `rgb_add_noise`, which need neighbouring pixels, are left out; values stay in
//! floating point between the operations (PIL and OpenCV round to 8 bits after each).

use rand::Rng;
use rand::seq::SliceRandom;

/// ITU-R 601 luma, PIL's `convert("L")`.
fn grey(c: &[f32; 3]) -> f32 {
    0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]
}

fn blend(c: &[f32; 3], other: [f32; 3], factor: f32) -> [f32; 3] {
    std::array::from_fn(|k| (other[k] + factor * (c[k] - other[k])).clamp(0.0, 1.0))
}

/// torchvision's `ColorJitter(brightness = 0.2, contrast = 0.2, saturation = 0.2, hue = 0.05)`:
/// the four adjustments in a random order, each with its factor drawn once per instance.
pub fn colour_jitter(colours: &mut [[f32; 3]], rng: &mut impl Rng) {
    let mut order = [0usize, 1, 2, 3];
    order.shuffle(rng);
    let brightness = rng.random_range(0.8f32..=1.2);
    let contrast = rng.random_range(0.8f32..=1.2);
    let saturation = rng.random_range(0.8f32..=1.2);
    let hue = rng.random_range(-0.05f32..=0.05);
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

/// The per-pixel parts of the official `rgb_add_noise` (applied to synthetic images): saturation
/// times U(1.25, 1.45) and value times U(1.15, 1.35) in HSV, then Gaussian noise of a standard
/// deviation drawn from `0..15` (or, one time in five, `0..25`) 8-bit levels, and one time in
/// five another N(0, 7) levels.
pub fn synthetic_noise(colours: &mut [[f32; 3]], rng: &mut impl Rng) {
    let saturation = rng.random_range(1.25f32..1.45);
    let value = rng.random_range(1.15f32..1.35);
    for c in colours.iter_mut() {
        let (h, s, v) = to_hsv(c);
        *c = from_hsv(h, (s * saturation).min(1.0), (v * value).min(1.0));
    }
    let sigma = if rng.random_bool(0.8) {
        rng.random_range(0..15)
    } else {
        rng.random_range(0..25)
    } as f32;
    let extra = rng.random_bool(0.2);
    for c in colours.iter_mut() {
        for k in c.iter_mut() {
            let mut level = *k * 255.0 + sigma * standard_normal(rng);
            if extra {
                level += 7.0 * standard_normal(rng);
            }
            *k = (level.clamp(0.0, 255.0)) / 255.0;
        }
    }
}

/// A standard normal draw (Box-Muller).
pub(crate) fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u: f32 = rng.random_range(f32::EPSILON..1.0);
    let v: f32 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
}

/// RGB in `[0, 1]` to hue, saturation and value in `[0, 1]`.
fn to_hsv(c: &[f32; 3]) -> (f32, f32, f32) {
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
fn from_hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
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
    fn the_jitter_stays_in_range_and_changes_colours_within_its_factors() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let original: Vec<[f32; 3]> = (0..50)
            .map(|i| [i as f32 / 50.0, 0.5, 1.0 - i as f32 / 50.0])
            .collect();
        let mut changed = 0;
        for _ in 0..20 {
            let mut colours = original.clone();
            colour_jitter(&mut colours, &mut rng);
            assert!(colours.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
            let moved = colours
                .iter()
                .zip(&original)
                .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max))
                .fold(0.0, f32::max);
            // Factors within 20 % and a hue turn of at most 5 % move no channel by more than
            // about a third.
            assert!(moved < 0.45, "{moved}");
            changed += usize::from(moved > 1e-3);
        }
        assert!(changed >= 19);
        let mut grey = vec![[0.5f32; 3]; 4];
        synthetic_noise(&mut grey, &mut rng);
        assert!(grey.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
    }
}
