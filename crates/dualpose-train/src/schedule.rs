//! The learning-rate schedule, one type for every stage.

/// The step schedule: `max(lr * rate^floor(step / every), floor)` for the 0-based `step` of
/// the stage (counted from the stage's first step); `every = 0` keeps the rate constant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Initial rate.
    pub lr: f64,
    /// Decay factor.
    pub rate: f64,
    /// Steps per decay (0: no decay).
    pub every: usize,
    /// Lowest rate.
    pub floor: f64,
}

impl Schedule {
    /// The schedule of `[optim]` (the first stage).
    pub fn of(optim: &crate::config::OptimSection) -> Self {
        Self {
            lr: optim.lr,
            rate: optim.lr_decay_rate,
            every: optim.lr_decay_steps,
            floor: optim.lr_floor,
        }
    }

    /// The schedule of `[iterative]` (the second stage): halved every `lr_decay_steps` of its
    /// own steps, with no floor.
    pub fn of_iterative(iterative: &crate::config::IterativeSection) -> Self {
        Self {
            lr: iterative.lr,
            rate: 0.5,
            every: iterative.lr_decay_steps,
            floor: 0.0,
        }
    }

    /// The learning rate of the stage's 0-based step `step`.
    pub fn at(&self, step: usize) -> f64 {
        let decays = step.checked_div(self.every).unwrap_or(0);
        let decays = i32::try_from(decays).unwrap_or(i32::MAX);
        (self.lr * self.rate.powi(decays)).max(self.floor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_halves_at_the_decay_points_and_stops_at_the_floor() {
        let s = Schedule {
            lr: 1e-4,
            rate: 0.5,
            every: 50_000,
            floor: 1e-6,
        };
        assert_eq!(s.at(0), 1e-4);
        assert_eq!(s.at(49_999), 1e-4);
        assert_eq!(s.at(50_000), 5e-5);
        assert_eq!(s.at(100_000), 2.5e-5);
        assert_eq!(s.at(299_999), 1e-4 / 32.0);
        assert_eq!(s.at(10_000_000), 1e-6);
        let constant = Schedule { every: 0, ..s };
        assert_eq!(constant.at(0), 1e-4);
        assert_eq!(constant.at(10_000_000), 1e-4);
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
