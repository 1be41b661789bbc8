//! The learning-rate schedule.

/// The step schedule: `max(lr * rate^floor(step / every), floor)` for 0-based `step`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Initial rate.
    pub lr: f64,
    /// Decay factor.
    pub rate: f64,
    /// Steps per decay.
    pub every: usize,
    /// Lowest rate.
    pub floor: f64,
}

impl Schedule {
    /// The schedule of `[optim]`.
    pub fn of(optim: &crate::config::OptimSection) -> Self {
        Self {
            lr: optim.lr,
            rate: optim.lr_decay_rate,
            every: optim.lr_decay_steps,
            floor: optim.lr_floor,
        }
    }

    /// The learning rate of 0-based step `step`.
    pub fn at(&self, step: usize) -> f64 {
        let decays = (step / self.every.max(1)) as i32;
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
    }
}
