//! VI-Net's colour handling of a training instance, on its points' colours in `[0, 1]`: the
//! official torchvision `ColorJitter(0.2, 0.2, 0.2, 0.05)`
//! ([`dualpose_data::colour::ColourJitter::OFFICIAL`]) and the per-pixel parts of
//! `rgb_add_noise`.
//!
//! Differences from the official code, which works on the image crop: the contrast's mean grey
//! is the instance's points' (the crop's background is not in the cache); the sharpening and the
//! two blurs of `rgb_add_noise`, which need neighbouring pixels, are left out; values stay in
//! floating point between the operations (PIL and OpenCV round to 8 bits after each).

use dualpose_data::colour::{from_hsv, to_hsv};
use rand::Rng;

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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_jitter_stays_in_range_and_changes_colours_within_its_factors() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let original: Vec<[f32; 3]> = (0..50)
            .map(|i| [i as f32 / 50.0, 0.5, 1.0 - i as f32 / 50.0])
            .collect();
        let mut changed = 0;
        for _ in 0..20 {
            let mut colours = original.clone();
            dualpose_data::colour::ColourJitter::OFFICIAL.apply(&mut colours, &mut rng);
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
