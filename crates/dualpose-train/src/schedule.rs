//! The learning-rate schedule, one type for every stage: step decay (DualPoseNet) or linear
//! warm-up then cosine decay (VI-Net). Both are pure functions of the stage's step, so a resumed
//! run continues on the same rates.

use serde::{Deserialize, Serialize};

/// Which schedule `[optim]` trains with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    /// `lr * rate^floor(step / every)` (DualPoseNet's halving every 50,000 steps).
    #[default]
    Step,
    /// Linear warm-up from `lr * warmup_factor`, then cosine decay to 0 at the last step
    /// (VI-Net's `WarmupCosineLR`).
    WarmupCosine,
}

/// The shape of a schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Multiplied by `rate` every `every` steps (`every = 0`: constant).
    Step {
        /// Decay factor.
        rate: f64,
        /// Steps per decay (0: no decay).
        every: usize,
    },
    /// detectron2's / gorilla's `WarmupCosineLR`:
    /// `lr * w(step) * (1 + cos(pi * step / total)) / 2`, with the linear warm-up factor
    /// `w = warmup_factor (1 - a) + a`, `a = step / warmup` for `step < warmup` and 1 after.
    WarmupCosine {
        /// Warm-up steps.
        warmup: usize,
        /// The factor of the first step.
        warmup_factor: f64,
        /// The step the cosine reaches 0 (VI-Net: 200,000); held there after it.
        total: usize,
    },
}

/// A stage's schedule: `max(lr * shape(step), floor)` for the 0-based `step` of the stage
/// (counted from the stage's first step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Initial (peak) rate.
    pub lr: f64,
    /// How it changes.
    pub shape: Shape,
    /// Lowest rate.
    pub floor: f64,
}

impl Schedule {
    /// The step schedule `max(lr * rate^floor(step / every), floor)`.
    pub fn step(lr: f64, rate: f64, every: usize, floor: f64) -> Self {
        Self {
            lr,
            shape: Shape::Step { rate, every },
            floor,
        }
    }

    /// The learning rate of the stage's 0-based step `step`.
    pub fn at(&self, step: usize) -> f64 {
        let factor = match self.shape {
            Shape::Step { rate, every } => {
                let decays = step.checked_div(every).unwrap_or(0);
                rate.powi(i32::try_from(decays).unwrap_or(i32::MAX))
            }
            Shape::WarmupCosine {
                warmup,
                warmup_factor,
                total,
            } => {
                let warm = if step < warmup {
                    let a = step as f64 / warmup as f64;
                    warmup_factor * (1.0 - a) + a
                } else {
                    1.0
                };
                let progress = (step.min(total) as f64) / (total.max(1) as f64);
                warm * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
            }
        };
        (self.lr * factor).max(self.floor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_halves_at_the_decay_points_and_stops_at_the_floor() {
        let s = Schedule::step(1e-4, 0.5, 50_000, 1e-6);
        assert_eq!(s.at(0), 1e-4);
        assert_eq!(s.at(49_999), 1e-4);
        assert_eq!(s.at(50_000), 5e-5);
        assert_eq!(s.at(100_000), 2.5e-5);
        assert_eq!(s.at(299_999), 1e-4 / 32.0);
        assert_eq!(s.at(10_000_000), 1e-6);
        let constant = Schedule::step(1e-4, 0.5, 0, 1e-6);
        assert_eq!(constant.at(0), 1e-4);
        assert_eq!(constant.at(10_000_000), 1e-4);
    }

    #[test]
    fn warm_up_then_cosine_matches_the_official_formula() {
        let s = Schedule {
            lr: 1e-3,
            shape: Shape::WarmupCosine {
                warmup: 2000,
                warmup_factor: 0.001,
                total: 200_000,
            },
            floor: 0.0,
        };
        let official = |it: f64| {
            let w = if it < 2000.0 {
                let a = it / 2000.0;
                0.001 * (1.0 - a) + a
            } else {
                1.0
            };
            1e-3 * w * 0.5 * (1.0 + (std::f64::consts::PI * it / 200_000.0).cos())
        };
        for step in [0usize, 1, 999, 1999, 2000, 2001, 50_000, 100_000, 199_999] {
            let (got, want) = (s.at(step), official(step as f64));
            assert!(
                (got - want).abs() <= 1e-15 * want.max(1e-12),
                "{step}: {got} {want}"
            );
        }
        assert!(
            (s.at(0) - 1e-6).abs() < 1e-18,
            "starts at lr * warmup_factor"
        );
        assert!(s.at(1999) < s.at(2000), "rises through the warm-up");
        assert!((s.at(100_000) - 5e-4 * (1.0 + (0.5 * std::f64::consts::PI).cos())).abs() < 1e-15);
        assert_eq!(s.at(200_000), 0.0);
        assert_eq!(s.at(500_000), 0.0, "held at the end, not rising again");
        let floored = Schedule { floor: 1e-6, ..s };
        assert_eq!(floored.at(200_000), 1e-6);
    }

    #[test]
    fn the_second_stage_halves_without_a_floor() {
        let it = crate::config::IterativeSection {
            lr: 1e-3,
            lr_decay_steps: 10,
            ..Default::default()
        };
        let s = Schedule::of_iterative(&it);
        assert_eq!(
            (s.at(0), s.at(9), s.at(10), s.at(25)),
            (1e-3, 1e-3, 5e-4, 2.5e-4)
        );
        assert_eq!(s.at(10 * 80), 1e-3 * 0.5f64.powi(80));
    }
}
